/* The per-step wire codec in C: a CPython extension module (protocol_native.py builds and loads it).
 *
 * Three functions, each the whole of one fast path of orchestrator/runtime/protocol_codec.py in a
 * single call, with the same rules (docs/protocol.md, Validation):
 *
 *   decode_into(buf, expect_step, head_pre, n_joints, payload_len, sat_row, out) -> t or None
 *       A SAMPLE or COMMAND: the first 24 header bytes equal `head_pre` (magic, version, kind,
 *       run tag), the length is 48 + payload_len, step == expect_step, n_joints and payload_len
 *       as declared, a known sender role, t and every float64 value finite and, with sat_row >= 0,
 *       every value of row `sat_row` (n_joints values) 0 or 1. On success the payload is copied
 *       into `out` (a writable C-contiguous buffer of payload_len bytes) and t is returned; on any
 *       failed rule None (the caller then decodes with the Python decoder, which names the rule).
 *   encode(head_pre, step, t, head_post, body_len, arrays) -> bytes or None
 *       header (head_pre, step, t, head_post) + the bytes of each array of the tuple/list `arrays`
 *       in order; None unless every array is a C-contiguous float64 buffer and together they hold
 *       body_len bytes (the caller then takes its general path).
 *   finish(frame, step, t) -> bytes
 *       writes step and t into header bytes 24..39 of the bytearray `frame` and returns a copy.
 *
 * The wire is little-endian: this file compiles only on a little-endian host (elsewhere the
 * Python codec serves). Nothing here allocates but the returned objects.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the native wire codec needs a little-endian host"
#endif

enum { HEADER_SIZE = 48, HEAD_PRE = 24, ROLE_NONE = 0xFFFF, MAX_ROLE = 2 };

/* An int argument, or -2 (with no error set) when it is not one. */
static long long int_arg(PyObject *o) {
    long long v = PyLong_AsLongLong(o);
    if (v == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return -2;
    }
    return v;
}

static PyObject *decode_into(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "decode_into(buf, expect_step, head_pre, n_joints, payload_len, "
                                         "sat_row, out) takes 7 arguments");
        return NULL;
    }
    PyObject *buf = args[0], *pre = args[2];
    if (!PyBytes_CheckExact(buf) || !PyBytes_CheckExact(pre) || PyBytes_GET_SIZE(pre) != HEAD_PRE)
        Py_RETURN_NONE;
    long long expect = int_arg(args[1]), n = int_arg(args[3]), plen = int_arg(args[4]), sat = int_arg(args[5]);
    if (expect == -2 || n < 1 || plen < 0 || sat < -1)
        Py_RETURN_NONE;
    const char *p = PyBytes_AS_STRING(buf);
    if (PyBytes_GET_SIZE(buf) != HEADER_SIZE + plen || memcmp(p, PyBytes_AS_STRING(pre), HEAD_PRE) != 0)
        Py_RETURN_NONE;
    int64_t step;
    double t;
    uint16_t nj, role;
    uint32_t pl;
    memcpy(&step, p + 24, 8);
    memcpy(&t, p + 32, 8);
    memcpy(&nj, p + 40, 2);
    memcpy(&role, p + 42, 2);
    memcpy(&pl, p + 44, 4);
    if (step != expect || nj != n || (long long)pl != plen || (role > MAX_ROLE && role != ROLE_NONE) || !isfinite(t))
        Py_RETURN_NONE;
    const char *body = p + HEADER_SIZE;
    Py_ssize_t count = (Py_ssize_t)(plen / 8);
    for (Py_ssize_t i = 0; i < count; i++) {
        double x;
        memcpy(&x, body + 8 * i, 8);
        if (!isfinite(x))
            Py_RETURN_NONE;
    }
    if (sat >= 0) {
        if ((sat + 1) * n > count)
            Py_RETURN_NONE;
        for (long long j = 0; j < n; j++) {
            double x;
            memcpy(&x, body + 8 * (sat * n + j), 8);
            if (!(x == 0.0 || x == 1.0)) /* -0.0 == 0.0, as the Python rule x * x == x */
                Py_RETURN_NONE;
        }
    }
    Py_buffer view;
    if (PyObject_GetBuffer(args[6], &view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    if (view.len != plen) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "decode_into: `out` does not hold payload_len bytes");
        return NULL;
    }
    memcpy(view.buf, body, (size_t)plen);
    PyBuffer_Release(&view);
    return PyFloat_FromDouble(t);
}

/* 1 if `view` holds float64 values (format "d", "<d" or "=d"), else 0. */
static int is_float64(const Py_buffer *view) {
    const char *f = view->format;
    if (view->itemsize != 8 || f == NULL)
        return 0;
    if (f[0] == '<' || f[0] == '=' || f[0] == '@')
        f++;
    return f[0] == 'd' && f[1] == '\0';
}

static PyObject *encode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "encode(head_pre, step, t, head_post, body_len, arrays) takes 6 arguments");
        return NULL;
    }
    PyObject *pre = args[0], *post = args[3], *arrays = args[5];
    if (!PyBytes_CheckExact(pre) || PyBytes_GET_SIZE(pre) != HEAD_PRE || !PyBytes_CheckExact(post)
        || PyBytes_GET_SIZE(post) != 8 || !(PyTuple_CheckExact(arrays) || PyList_CheckExact(arrays)))
        Py_RETURN_NONE;
    long long body_len = int_arg(args[4]);
    int64_t step = (int64_t)PyLong_AsLongLong(args[1]);
    if (step == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    double t = PyFloat_AsDouble(args[2]);
    if (t == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (body_len < 0)
        Py_RETURN_NONE;
    PyObject *out = PyBytes_FromStringAndSize(NULL, HEADER_SIZE + body_len);
    if (out == NULL)
        return NULL;
    char *o = PyBytes_AS_STRING(out);
    memcpy(o, PyBytes_AS_STRING(pre), HEAD_PRE);
    memcpy(o + 24, &step, 8);
    memcpy(o + 32, &t, 8);
    memcpy(o + 40, PyBytes_AS_STRING(post), 8);
    Py_ssize_t m = PySequence_Fast_GET_SIZE(arrays), off = 0;
    PyObject **items = PySequence_Fast_ITEMS(arrays);
    for (Py_ssize_t i = 0; i < m; i++) {
        Py_buffer view;
        if (PyObject_GetBuffer(items[i], &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            goto general;
        }
        int ok = is_float64(&view) && off + view.len <= body_len;
        if (ok)
            memcpy(o + HEADER_SIZE + off, view.buf, (size_t)view.len);
        off += view.len;
        PyBuffer_Release(&view);
        if (!ok)
            goto general;
    }
    if (off == body_len)
        return out;
general:
    Py_DECREF(out);
    Py_RETURN_NONE;
}

static PyObject *finish(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 3 || !PyByteArray_CheckExact(args[0]) || PyByteArray_GET_SIZE(args[0]) < HEADER_SIZE) {
        PyErr_SetString(PyExc_TypeError, "finish(frame: bytearray of >= 48 bytes, step, t)");
        return NULL;
    }
    int64_t step = (int64_t)PyLong_AsLongLong(args[1]);
    if (step == -1 && PyErr_Occurred())
        return NULL;
    double t = PyFloat_AsDouble(args[2]);
    if (t == -1.0 && PyErr_Occurred())
        return NULL;
    char *f = PyByteArray_AS_STRING(args[0]);
    memcpy(f + 24, &step, 8);
    memcpy(f + 32, &t, 8);
    return PyBytes_FromStringAndSize(f, PyByteArray_GET_SIZE(args[0]));
}

static PyMethodDef methods[] = {
    {"decode_into", (PyCFunction)(void (*)(void))decode_into, METH_FASTCALL,
     "decode_into(buf, expect_step, head_pre, n_joints, payload_len, sat_row, out) -> t or None"},
    {"encode", (PyCFunction)(void (*)(void))encode, METH_FASTCALL,
     "encode(head_pre, step, t, head_post, body_len, arrays) -> bytes or None"},
    {"finish", (PyCFunction)(void (*)(void))finish, METH_FASTCALL, "finish(frame, step, t) -> bytes"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_smcspo_wire", "smcspo-cosim's per-step wire codec in C",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__smcspo_wire(void) { return PyModule_Create(&module); }
