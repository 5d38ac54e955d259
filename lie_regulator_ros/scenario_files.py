"""
The scenario files shipped with the package (``config/*.yaml``) and where they are found.

The ROS demo and the ``lie-regulator`` command both default to the paper's backstepping
scenario; this module sits below both so that neither imports the other for it.
"""

from pathlib import Path

DEFAULT_DEMO_CONFIG = 'config/paper_so3_backstepping.yaml'


def default_demo_config() -> str:
    """
    Path of the default demo scenario (paper_so3_backstepping.yaml).

    Looked up relative to the working directory, then the source tree, then the installed
    share directory of the package.
    """
    name = Path(DEFAULT_DEMO_CONFIG).name
    candidates = [Path(DEFAULT_DEMO_CONFIG),
                  Path(__file__).resolve().parents[1] / 'config' / name]
    try:
        # optional: ament_index_python comes with ROS; a pip install of the simulator has none
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('lie_regulator_ros'))
                          / 'config' / name)
    except Exception:  # noqa: B902 - ament_index missing or package not installed
        pass
    for path in candidates:
        if path.is_file():
            return str(path)
    return DEFAULT_DEMO_CONFIG
