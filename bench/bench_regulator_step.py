"""
Benchmark 1: cost of one regulator step, the package against a straight transcription.

Variants, all on the paper's backstepping scenario (config/paper_so3_backstepping.yaml),
timed call by call (perf_counter_ns around each call) over pre-generated random valid
inputs (uniform random R, R_d, y_i = R^T R_d y°_i, normal Omega and delta), in interleaved
rounds so that machine noise hits every variant alike:

* node step (kernel): ``SampledRegulator(cfg).step(state, y, rate, dt)`` as the regulator
  node calls it (the compiled kernel when built, else the Python float kernel; the row
  names the backend, ``NUMBA_DISABLE_JIT=1`` runs the kernel as Python; the returned state is fed
  to the next call);
* node step (numpy reference): the same with ``SampledRegulator(cfg, fast=False)``;
* SO(3) law (numpy): :func:`lie_regulator_ros.control.so3.backstepping_law`;
* general Theorem 1 law on SO(3): ``theorem1_law(lie.SO3, ...)`` and the node step of a
  ``SampledRegulator`` in mode 'general';
* baselines: :mod:`baseline_transcription` (the printed equations, one numpy call per
  symbol), for Proposition 3 and for Theorem 1.

The node step does more than the transcription (gyro attitude propagation, the exact ZOH
internal-model update, the next state), so the ratio is conservative for the package.
"""

from dataclasses import replace
import gc
import sys
import time
from typing import Callable

import numpy as np

import baseline_transcription as bt
import harness
from lie_regulator_ros import lie
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.control import so3 as so3_laws
from lie_regulator_ros.control.measurements import so3_body_measurements
from lie_regulator_ros.control.regulator import SampledRegulator
from lie_regulator_ros.control.theorem1 import theorem1_law

NAME = 'regulator_step'
P50_TARGET_US = 2.0
RATIO_TARGET = 5.0
INFO_ONLY = ('node_step_numpy', 'law_numpy')


def make_inputs(scenario, n: int, seed: int = 7) -> dict:
    """Pre-generate n random valid inputs of the SO(3) laws (arrays with leading axis n)."""
    rng = np.random.default_rng(seed)
    reg = scenario.regulator
    R = harness.random_rotations(rng, n)
    R_d = harness.random_rotations(rng, n)
    y = so3_body_measurements(R, R_d, reg.measurements.y_ring)
    return {'R': R, 'y': np.ascontiguousarray(y), 'rate': rng.normal(size=(n, 3)),
            'delta': 0.5 * rng.normal(size=(n, reg.internal_model.state_dim))}


def _stateless(fn: Callable[[int], object]) -> Callable[[np.ndarray, int], None]:
    """Wrap fn(i) as a timing loop over the indices idx writing per-call ns into out."""
    def loop(out: np.ndarray, idx: np.ndarray) -> None:
        clock = time.perf_counter_ns
        for j, i in enumerate(idx.tolist()):
            t0 = clock()
            fn(i)
            out[j] = clock() - t0
    return loop


def _stepper(reg: SampledRegulator, inputs: dict, dt: float
             ) -> Callable[[np.ndarray, np.ndarray], None]:
    """Build a timing loop calling reg.step like the node does (state carried over)."""
    ys, rates = inputs['y'], inputs['rate']
    holder = {'state': reg.initial_state()}

    def loop(out: np.ndarray, idx: np.ndarray) -> None:
        clock = time.perf_counter_ns
        step = reg.step
        state = holder['state']
        for j, i in enumerate(idx.tolist()):
            y, rate = ys[i], rates[i]
            t0 = clock()
            _command, state, _info = step(state, y, rate, dt)
            out[j] = clock() - t0
        holder['state'] = state
    return loop


def build_variants(scenario, inputs: dict) -> dict:
    """Return {key: (label, timing loop)} of every timed variant."""
    cfg = scenario.regulator
    dt = scenario.control_period
    gains, exo, meas, J = cfg.gains, cfg.internal_model, cfg.measurements, cfg.inertia
    R, y, rate, delta = inputs['R'], inputs['y'], inputs['rate'], inputs['delta']
    S, C, y_ref = exo.S, exo.C, meas.y_ref
    k_p, k_i, k_d = gains.k_p, gains.k_i, gains.k_d
    general = replace(cfg, mode='general')
    so3 = lie.SO3
    return {
        'node_step_kernel': ('SO(3) backstepping, node step (SampledRegulator.step, kernel)',
                             _stepper(SampledRegulator(cfg), inputs, dt)),
        'node_step_numpy': ('SO(3) backstepping, node step (fast=False, numpy laws)',
                            _stepper(SampledRegulator(cfg, fast=False), inputs, dt)),
        'law_numpy': ('SO(3) backstepping law (control.so3.backstepping_law)', _stateless(
            lambda i: so3_laws.backstepping_law(R[i], rate[i], y[i], delta[i], J, gains, exo,
                                                meas, law=cfg.law))),
        'transcription_bs': ('printed (SO3-BS-Gamma/Beta) transcription', _stateless(
            lambda i: bt.backstepping_transcription(R[i], rate[i], y[i], delta[i], J, k_p,
                                                    k_i, k_d, S, C, y_ref, bt.PRINTED))),
        'general_law': ('Theorem 1 law on SO(3) (theorem1_law, lie.SO3)', _stateless(
            lambda i: theorem1_law(so3, R[i], y[i], delta[i], gains, exo, meas))),
        'general_step': ("Theorem 1 on SO(3), node step (SampledRegulator, mode 'general')",
                         _stepper(SampledRegulator(general), inputs, dt)),
        'transcription_th1': ('printed (U_TH)-(beta_TH) transcription on SO(3)', _stateless(
            lambda i: bt.theorem1_transcription(R[i], y[i], delta[i], k_p, k_i, S, C,
                                                y_ref))),
    }


def measure(variants: dict, n_inputs: int, calls: dict, rounds: int, seed: int = 11) -> dict:
    """Time calls[key] calls per variant in interleaved rounds; return {key: ns array}."""
    rng = np.random.default_rng(seed)
    samples = {k: [] for k in variants}
    for _key, (_label, loop) in variants.items():       # warm-up (caches, first-call cost)
        loop(np.empty(200), rng.integers(0, n_inputs, 200))
    for r in range(rounds):
        order = list(variants)
        if r % 2:
            order.reverse()
        for key in order:
            per_round = calls[key] // rounds
            idx = rng.integers(0, n_inputs, per_round)
            out = np.empty(per_round)
            variants[key][1](out, idx)
            samples[key].append(out)
    return {k: np.concatenate(v) for k, v in samples.items()}


def run(quick: bool) -> dict:
    """Run the benchmark; quick: 10^4 calls per variant instead of 10^5."""
    scenario = load_scenario(harness.SCENARIO)
    calls, rounds = (10_000, 2) if quick else (100_000, 5)
    n_inputs = 4096 if quick else 20_000
    inputs = make_inputs(scenario, n_inputs)
    variants = build_variants(scenario, inputs)
    # The numpy reference path and the bare numpy law are extra information (no target):
    # a fifth of the calls keeps the run short.
    per_variant = {k: calls // 5 if k in INFO_ONLY else calls for k in variants}
    overhead = harness.timer_overhead_ns()
    gc_enabled = gc.isenabled()
    t0 = time.perf_counter()
    samples = measure(variants, n_inputs, per_variant, rounds)
    wall = time.perf_counter() - t0
    stats = {k: harness.percentiles_us(v) for k, v in samples.items()}
    # per-round p50 ratio (transcription / node step): the spread across rounds
    per_round = calls // rounds                 # both variants of the ratio have `calls`
    round_ratios = [
        float(np.median(samples['transcription_bs'][r * per_round:(r + 1) * per_round])
              / np.median(samples['node_step_kernel'][r * per_round:(r + 1) * per_round]))
        for r in range(rounds)]
    k, tb = stats['node_step_kernel'], stats['transcription_bs']
    g, gs, tt = stats['general_law'], stats['general_step'], stats['transcription_th1']
    ratio = tb['p50_us'] / k['p50_us']

    def pp(s: dict) -> str:
        return f"p50 {harness.fmt_us(s['p50_us'])}, p99 {harness.fmt_us(s['p99_us'])}"

    # 'numba' (compiled control.kernels) or 'python' (NUMBA_DISABLE_JIT=1)
    backend = SampledRegulator(scenario.regulator).backend
    rows = [
        harness.row(f'SO(3) backstepping step as the node calls it (kernel: {backend}): p50',
                    pp(k), pp(tb) + ' (printed transcription)', None,
                    f'p50 <= {P50_TARGET_US:g} us', k['p50_us'] <= P50_TARGET_US,
                    package_us=k, baseline_us=tb),
        harness.row('SO(3) backstepping step vs straight transcription (p50 ratio)',
                    harness.fmt_us(k['p50_us']), harness.fmt_us(tb['p50_us']), ratio,
                    f'>= {RATIO_TARGET:g}x', ratio >= RATIO_TARGET,
                    per_round_ratios=round_ratios),
        harness.row('SO(3) backstepping, numpy reference path (fast=False step)',
                    pp(stats['node_step_numpy']), pp(tb),
                    tb['p50_us'] / stats['node_step_numpy']['p50_us']),
        harness.row('SO(3) backstepping law, batched numpy (backstepping_law, 1 state)',
                    pp(stats['law_numpy']), pp(tb), tb['p50_us'] / stats['law_numpy']['p50_us']),
        harness.row('Theorem 1 law on SO(3) (theorem1_law)', pp(g),
                    pp(tt) + ' (printed transcription)', tt['p50_us'] / g['p50_us']),
        harness.row("Theorem 1 on SO(3), node step (mode 'general')", pp(gs), pp(tt),
                    tt['p50_us'] / gs['p50_us']),
    ]
    # Where the node step's time goes.
    reg = SampledRegulator(scenario.regulator)
    state = reg.initial_state()
    ys, rates, dt = inputs['y'], inputs['rate'], scenario.control_period
    n_prof = 5_000 if quick else 20_000

    def profiled() -> None:
        s = state
        for i in range(n_prof):
            _c, s, _info = reg.step(s, ys[i % n_inputs], rates[i % n_inputs], dt)
    prof = harness.profile_top(profiled, top=15)
    prof['calls'] = n_prof
    details = {
        'labels': {k: v[0] for k, v in variants.items()},
        'stats_us': stats, 'calls_per_variant': per_variant, 'rounds': rounds,
        'distinct_inputs': n_inputs, 'timer_overhead_ns': overhead,
        'gc_enabled': gc_enabled, 'wall_s': wall, 'dt': dt, 'law': scenario.regulator.law,
        'kernel_backend': backend,
        'per_round_ratio_transcription_over_kernel': round_ratios,
    }
    notes = [
        f'{calls} calls per variant ({calls // 5} for the numpy reference step and the bare '
        f'numpy law) in {rounds} interleaved rounds over {n_inputs} '
        f'pre-generated random inputs; per-call times include the timer pair '
        f'(~{overhead:.0f} ns); gc enabled as in the node.',
        'The node step also propagates the gyro attitude, updates the internal model '
        '(exact ZOH) and builds the next state: more work than the transcription, which '
        'only evaluates Gamma, beta, delta\'.',
    ]
    return harness.result(NAME, quick, rows, details, {'node_step_kernel': prof}, notes)


def main(argv=None) -> int:
    """Run from the command line (``--quick`` for a short run)."""
    return harness.bench_main(NAME, run, argv)


if __name__ == '__main__':
    sys.exit(main())
