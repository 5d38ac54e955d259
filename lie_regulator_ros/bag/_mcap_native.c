/*
 * Compiled MCAP message queue of the bag writer: the recorder's per-message path in C.
 *
 * Mirrors the pure-Python queue of lie_regulator_ros/bag/writer.py (_PyRecordQueue, the
 * reference and the fallback when this module is not built); both produce the same
 * records, so the bag file is the same byte for byte (test/bag/test_writer.py).
 *
 * RecordQueue(chunk_size)
 *     append(channel_id, log_time, data, publish_time, sequence) -> bool
 *         Queue one MCAP Message record (opcode 0x05, uint64 record length, uint16
 *         channel_id, uint32 sequence, uint64 log_time, uint64 publish_time, data), all
 *         little-endian; True when base + queued bytes exceed chunk_size (the owner then
 *         hands the records to mcap and finalises the chunk).
 *     take() -> (records: bytes, index: {channel_id: bytes}, count, min_log_time,
 *                max_log_time, counts: {channel_id: int})
 *         The queued records, each channel's message index entries (uint64 log_time,
 *         uint64 chunk offset = base + offset in the queue, pairs), and empties the queue.
 *     base: the chunk offset at which the queued records will be written.
 *     pending: the number of queued messages.
 * Tap(publish, queue, channel_id, on_full, fallback)
 *     A replacement for a publisher's publish(msg): calls publish(msg), then queues a
 *     bytes message with log_time = publish_time = CLOCK_REALTIME in ns (on_full() when
 *     the chunk is full) or calls fallback(msg) for anything else.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>

#include <stdint.h>
#include <string.h>
#include <time.h>

#define HEADER_SIZE 31  /* 1 + 8 + 2 + 4 + 8 + 8 */

typedef struct {
    PyObject_HEAD
    char *buf;
    Py_ssize_t len, cap;
    uint16_t *channels;
    uint64_t *times, *offsets;
    Py_ssize_t n, ncap;
    Py_ssize_t base;
    Py_ssize_t chunk_size;
} RecordQueue;

static void
put_u16(char *p, uint16_t v)
{
    p[0] = (char)(v & 0xff);
    p[1] = (char)(v >> 8);
}

static void
put_u32(char *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) {
        p[i] = (char)((v >> (8 * i)) & 0xff);
    }
}

static void
put_u64(char *p, uint64_t v)
{
    for (int i = 0; i < 8; i++) {
        p[i] = (char)((v >> (8 * i)) & 0xff);
    }
}

static int
reserve(RecordQueue *q, Py_ssize_t bytes)
{
    if (q->len + bytes > q->cap) {
        Py_ssize_t cap = q->cap ? q->cap : 65536;
        while (cap < q->len + bytes) {
            cap *= 2;
        }
        char *buf = PyMem_Realloc(q->buf, (size_t)cap);
        if (buf == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        q->buf = buf;
        q->cap = cap;
    }
    if (q->n == q->ncap) {
        Py_ssize_t ncap = q->ncap ? 2 * q->ncap : 1024;
        uint16_t *c = PyMem_Realloc(q->channels, (size_t)ncap * sizeof(uint16_t));
        if (c == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        q->channels = c;
        uint64_t *t = PyMem_Realloc(q->times, (size_t)ncap * sizeof(uint64_t));
        if (t == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        q->times = t;
        uint64_t *o = PyMem_Realloc(q->offsets, (size_t)ncap * sizeof(uint64_t));
        if (o == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        q->offsets = o;
        q->ncap = ncap;
    }
    return 0;
}

/* Queue one record; return 1 if the chunk is full, 0 if not, -1 on error. */
static int
queue_append(RecordQueue *q, unsigned long channel_id, unsigned long long log_time,
             const char *data, Py_ssize_t size, unsigned long long publish_time,
             unsigned long sequence)
{
    if (reserve(q, HEADER_SIZE + size) < 0) {
        return -1;
    }
    char *p = q->buf + q->len;
    p[0] = 0x05;
    put_u64(p + 1, (uint64_t)(22 + size));
    put_u16(p + 9, (uint16_t)channel_id);
    put_u32(p + 11, (uint32_t)sequence);
    put_u64(p + 15, (uint64_t)log_time);
    put_u64(p + 23, (uint64_t)publish_time);
    memcpy(p + HEADER_SIZE, data, (size_t)size);
    q->channels[q->n] = (uint16_t)channel_id;
    q->times[q->n] = (uint64_t)log_time;
    q->offsets[q->n] = (uint64_t)q->len;
    q->n += 1;
    q->len += HEADER_SIZE + size;
    return q->base + q->len > q->chunk_size;
}

static int
RecordQueue_init(RecordQueue *q, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"chunk_size", NULL};
    Py_ssize_t chunk_size;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "n", kwlist, &chunk_size)) {
        return -1;
    }
    if (chunk_size < 1) {
        PyErr_SetString(PyExc_ValueError, "chunk_size: must be >= 1");
        return -1;
    }
    q->chunk_size = chunk_size;
    return 0;
}

static void
RecordQueue_dealloc(RecordQueue *q)
{
    PyMem_Free(q->buf);
    PyMem_Free(q->channels);
    PyMem_Free(q->times);
    PyMem_Free(q->offsets);
    Py_TYPE(q)->tp_free((PyObject *)q);
}

static int
check_range(unsigned long long v, unsigned long long high, const char *name)
{
    if (v > high) {
        PyErr_Format(PyExc_OverflowError, "%s: must be in [0, %llu], got %llu", name, high, v);
        return -1;
    }
    return 0;
}

static PyObject *
RecordQueue_append(RecordQueue *q, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError,
                        "append(channel_id, log_time, data, publish_time, sequence)");
        return NULL;
    }
    unsigned long long channel_id = PyLong_AsUnsignedLongLong(args[0]);
    unsigned long long log_time = PyLong_AsUnsignedLongLong(args[1]);
    unsigned long long publish_time = PyLong_AsUnsignedLongLong(args[3]);
    unsigned long long sequence = PyLong_AsUnsignedLongLong(args[4]);
    if (PyErr_Occurred()) {
        return NULL;
    }
    if (check_range(channel_id, 0xffff, "channel_id") < 0
        || check_range(sequence, 0xffffffffULL, "sequence") < 0) {
        return NULL;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(args[2], &view, PyBUF_SIMPLE) < 0) {
        return NULL;
    }
    int full = queue_append(q, (unsigned long)channel_id, log_time, view.buf, view.len,
                            publish_time, (unsigned long)sequence);
    PyBuffer_Release(&view);
    if (full < 0) {
        return NULL;
    }
    return PyBool_FromLong(full);
}

static PyObject *
RecordQueue_take(RecordQueue *q, PyObject *Py_UNUSED(ignored))
{
    PyObject *records = PyBytes_FromStringAndSize(q->buf, q->len);
    PyObject *index = PyDict_New();
    PyObject *counts = PyDict_New();
    if (records == NULL || index == NULL || counts == NULL) {
        goto fail;
    }
    uint64_t lo = 0, hi = 0;
    /* One packed (log_time, offset) run per channel, in queue order. */
    char *packed = NULL;
    if (q->n > 0) {
        packed = PyMem_Malloc((size_t)q->n * 16);
        if (packed == NULL) {
            PyErr_NoMemory();
            goto fail;
        }
        lo = hi = q->times[0];
    }
    unsigned char *done = q->n > 0 ? PyMem_Calloc((size_t)q->n, 1) : NULL;
    if (q->n > 0 && done == NULL) {
        PyMem_Free(packed);
        PyErr_NoMemory();
        goto fail;
    }
    for (Py_ssize_t i = 0; i < q->n; i++) {
        uint64_t t = q->times[i];
        if (t < lo) {
            lo = t;
        }
        if (t > hi) {
            hi = t;
        }
        if (done[i]) {
            continue;
        }
        uint16_t c = q->channels[i];
        Py_ssize_t m = 0;
        for (Py_ssize_t j = i; j < q->n; j++) {
            if (!done[j] && q->channels[j] == c) {
                done[j] = 1;
                put_u64(packed + 16 * m, q->times[j]);
                put_u64(packed + 16 * m + 8, (uint64_t)q->base + q->offsets[j]);
                m++;
            }
        }
        PyObject *key = PyLong_FromUnsignedLong(c);
        PyObject *run = PyBytes_FromStringAndSize(packed, 16 * m);
        PyObject *count = PyLong_FromSsize_t(m);
        int bad = key == NULL || run == NULL || count == NULL
            || PyDict_SetItem(index, key, run) < 0 || PyDict_SetItem(counts, key, count) < 0;
        Py_XDECREF(key);
        Py_XDECREF(run);
        Py_XDECREF(count);
        if (bad) {
            PyMem_Free(packed);
            PyMem_Free(done);
            goto fail;
        }
    }
    PyMem_Free(packed);
    PyMem_Free(done);
    Py_ssize_t n = q->n;
    q->n = 0;
    q->base += q->len;
    q->len = 0;
    return Py_BuildValue("(NNnKKN)", records, index, n, (unsigned long long)lo,
                         (unsigned long long)hi, counts);
fail:
    Py_XDECREF(records);
    Py_XDECREF(index);
    Py_XDECREF(counts);
    return NULL;
}

static PyMethodDef RecordQueue_methods[] = {
    {"append", (PyCFunction)(void (*)(void))RecordQueue_append, METH_FASTCALL,
     "append(channel_id, log_time, data, publish_time, sequence) -> chunk full"},
    {"take", (PyCFunction)RecordQueue_take, METH_NOARGS,
     "take() -> (records, index, count, min_log_time, max_log_time, counts)"},
    {NULL, NULL, 0, NULL}
};

static PyMemberDef RecordQueue_members[] = {
    {"base", T_PYSSIZET, offsetof(RecordQueue, base), 0,
     "chunk offset at which the queued records will be written"},
    {"pending", T_PYSSIZET, offsetof(RecordQueue, n), READONLY, "queued messages"},
    {NULL, 0, 0, 0, NULL}
};

static PyTypeObject RecordQueueType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "lie_regulator_ros.bag._mcap_native.RecordQueue",
    .tp_basicsize = sizeof(RecordQueue),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Queue of MCAP Message records (see the module docstring).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)RecordQueue_init,
    .tp_dealloc = (destructor)RecordQueue_dealloc,
    .tp_methods = RecordQueue_methods,
    .tp_members = RecordQueue_members,
};

typedef struct {
    PyObject_HEAD
    PyObject *publish, *queue, *on_full, *fallback;
    unsigned long channel_id;
    vectorcallfunc vectorcall;
} Tap;

static PyObject *
Tap_vectorcall(PyObject *self, PyObject *const *args, size_t nargsf, PyObject *kwnames)
{
    Tap *tap = (Tap *)self;
    Py_ssize_t nargs = PyVectorcall_NARGS(nargsf);
    if (nargs != 1 || kwnames != NULL) {
        PyErr_SetString(PyExc_TypeError, "publish(msg) takes one argument");
        return NULL;
    }
    PyObject *msg = args[0];
    PyObject *r = PyObject_CallOneArg(tap->publish, msg);
    if (r == NULL) {
        return NULL;
    }
    Py_DECREF(r);
    if (!PyBytes_CheckExact(msg)) {
        return PyObject_CallOneArg(tap->fallback, msg);
    }
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    unsigned long long now = (unsigned long long)ts.tv_sec * 1000000000ULL
        + (unsigned long long)ts.tv_nsec;
    int full = queue_append((RecordQueue *)tap->queue, tap->channel_id, now,
                            PyBytes_AS_STRING(msg), PyBytes_GET_SIZE(msg), now, 0);
    if (full < 0) {
        return NULL;
    }
    if (full) {
        return PyObject_CallNoArgs(tap->on_full);
    }
    Py_RETURN_NONE;
}

static int
Tap_init(Tap *tap, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"publish", "queue", "channel_id", "on_full", "fallback", NULL};
    PyObject *publish, *queue, *on_full, *fallback;
    unsigned long channel_id;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OO!kOO", kwlist, &publish,
                                     &RecordQueueType, &queue, &channel_id, &on_full,
                                     &fallback)) {
        return -1;
    }
    if (channel_id > 0xffff) {
        PyErr_SetString(PyExc_OverflowError, "channel_id: must be in [0, 65535]");
        return -1;
    }
    Py_INCREF(publish);
    Py_INCREF(queue);
    Py_INCREF(on_full);
    Py_INCREF(fallback);
    Py_XSETREF(tap->publish, publish);
    Py_XSETREF(tap->queue, queue);
    Py_XSETREF(tap->on_full, on_full);
    Py_XSETREF(tap->fallback, fallback);
    tap->channel_id = channel_id;
    tap->vectorcall = Tap_vectorcall;
    return 0;
}

static int
Tap_traverse(Tap *tap, visitproc visit, void *arg)
{
    Py_VISIT(tap->publish);
    Py_VISIT(tap->queue);
    Py_VISIT(tap->on_full);
    Py_VISIT(tap->fallback);
    return 0;
}

static int
Tap_clear(Tap *tap)
{
    Py_CLEAR(tap->publish);
    Py_CLEAR(tap->queue);
    Py_CLEAR(tap->on_full);
    Py_CLEAR(tap->fallback);
    return 0;
}

static void
Tap_dealloc(Tap *tap)
{
    PyObject_GC_UnTrack(tap);
    Tap_clear(tap);
    Py_TYPE(tap)->tp_free((PyObject *)tap);
}

static PyObject *
Tap_call(PyObject *self, PyObject *args, PyObject *kwds)
{
    return PyVectorcall_Call(self, args, kwds);
}

static PyTypeObject TapType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "lie_regulator_ros.bag._mcap_native.Tap",
    .tp_basicsize = sizeof(Tap),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "publish(msg) that also queues the message (see the module docstring).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Tap_init,
    .tp_dealloc = (destructor)Tap_dealloc,
    .tp_traverse = (traverseproc)Tap_traverse,
    .tp_clear = (inquiry)Tap_clear,
    .tp_call = Tap_call,
    .tp_vectorcall_offset = offsetof(Tap, vectorcall),
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_mcap_native",
    "Compiled MCAP message queue and publisher tap (see the C file's header).", -1, NULL,
};

PyMODINIT_FUNC
PyInit__mcap_native(void)
{
    if (PyType_Ready(&RecordQueueType) < 0 || PyType_Ready(&TapType) < 0) {
        return NULL;
    }
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) {
        return NULL;
    }
    Py_INCREF(&RecordQueueType);
    if (PyModule_AddObject(m, "RecordQueue", (PyObject *)&RecordQueueType) < 0) {
        Py_DECREF(&RecordQueueType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&TapType);
    if (PyModule_AddObject(m, "Tap", (PyObject *)&TapType) < 0) {
        Py_DECREF(&TapType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
