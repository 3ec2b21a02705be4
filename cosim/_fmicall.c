/* The master's three calls of every step (cosim/fmu.py, FmuSlave: fmi2GetReal, fmi2SetReal,
 * fmi2DoStep) made from C: the FMU's own functions with the same arguments, without ctypes' and
 * libffi's per-call conversions (~0.3-0.4 us a call). Optional: FmuSlave calls them through ctypes
 * where this module is not built.
 *
 * get(fn, component, vr, n, values, nogil) -> status     fmi2GetReal(component, vr, n, values)
 * get_finite(...same...) -> status, or -1 where the call succeeded and a value read is not finite
 * set(fn, component, vr, n, values, nogil) -> status     fmi2SetReal(component, vr, n, values)
 * set_from(fn, component, vr, n, values, base, src, nogil) -> status
 *     values[i] = base[src[i]] for i < n (src: intp indices), then fmi2SetReal as set()
 * get_into(fn, component, vr, n, values, base, dst, nogil) -> status, or -1 as get_finite
 *     fmi2GetReal into values, then base[dst[i]] = values[i] for i < n (dst: intp indices)
 * step(fn, component, t, h, nogil) -> status              fmi2DoStep(component, t, h, fmi2True)
 * program(ops) -> a program: a tuple of calls made once, each a tuple of 9 ints
 *     (kind, fn, component, vr, n, values, base, index, nogil), kind 0 step (vr .. index unused),
 *     1 get_finite, 2 get_into, 3 set_from; the addresses must stay valid as long as the program
 * run(program, t, h) -> None, or (k, status) for the first call k that returned a status worse
 *     than fmi2Warning or (gets) -1 for a value read that is not finite; the calls after k are not
 *     made. Every step is from t by h.
 *
 * fn, component, vr and values are addresses (Python ints); nogil releases the GIL during the call
 * (an FMU that runs Python in this interpreter takes it back at once: the master passes 0 for those).
 */
#define Py_LIMITED_API 0x030A0000
#include <Python.h>
#include <math.h>
#include <stddef.h>

typedef int (*values_fn)(void *c, const unsigned int *vr, size_t n, double *values);
typedef int (*step_fn)(void *c, double t, double h, int no_prior);

static int addresses(PyObject *const *args, int k, void **out)
{
    for (int i = 0; i < k; i++) {
        out[i] = PyLong_AsVoidPtr(args[i]);
        if (out[i] == NULL && PyErr_Occurred()) return -1;
    }
    if (out[0] == NULL || out[1] == NULL) {
        PyErr_SetString(PyExc_ValueError, "fn and component: expected addresses, not 0");
        return -1;
    }
    return 0;
}

static int all_finite(const double *v, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0;
    }
    return 1;
}

/* mode 0: get or set; 1: get, then -1 for a value read that is not finite; 2: set from base[src];
 * 3: get, scatter to base[dst], then -1 as mode 1 */
static PyObject *values_call(PyObject *const *args, Py_ssize_t nargs, const char *usage, int mode)
{
    const int gathered = mode >= 2;
    if (nargs != (gathered ? 8 : 6)) {
        PyErr_SetString(PyExc_TypeError, usage);
        return NULL;
    }
    void *p[3];
    if (addresses(args, 3, p)) return NULL;
    const size_t n = PyLong_AsSize_t(args[3]);
    void *values = PyLong_AsVoidPtr(args[4]);
    void *base = gathered ? PyLong_AsVoidPtr(args[5]) : NULL, *src = gathered ? PyLong_AsVoidPtr(args[6]) : NULL;
    const int nogil = PyObject_IsTrue(args[gathered ? 7 : 5]);
    if (PyErr_Occurred()) return NULL;
    if (n > 0 && (p[2] == NULL || values == NULL || (gathered && (base == NULL || src == NULL)))) {
        PyErr_SetString(PyExc_ValueError, "vr, values (and base, src): expected addresses, not 0");
        return NULL;
    }
    if (mode == 2) {
        const Py_ssize_t *ix = (const Py_ssize_t *)src;
        for (size_t i = 0; i < n; i++) ((double *)values)[i] = ((const double *)base)[ix[i]];
    }
    values_fn f = (values_fn)p[0];
    int status;
    if (nogil) {
        Py_BEGIN_ALLOW_THREADS
        status = f(p[1], (const unsigned int *)p[2], n, (double *)values);
        Py_END_ALLOW_THREADS
    } else {
        status = f(p[1], (const unsigned int *)p[2], n, (double *)values);
    }
    if (PyErr_Occurred()) return NULL; /* an FMU running Python left an error set: not ours to hide */
    if (mode == 3 && status <= 1) {
        const Py_ssize_t *ix = (const Py_ssize_t *)src;
        for (size_t i = 0; i < n; i++) ((double *)base)[ix[i]] = ((const double *)values)[i];
    }
    if ((mode == 1 || mode == 3) && status <= 1 && !all_finite((const double *)values, n)) return PyLong_FromLong(-1);
    return PyLong_FromLong(status);
}

static PyObject *get(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "get(fn, component, vr, n, values, nogil)", 0);
}

static PyObject *get_finite(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "get_finite(fn, component, vr, n, values, nogil)", 1);
}

static PyObject *set(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "set(fn, component, vr, n, values, nogil)", 0);
}

static PyObject *set_from(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "set_from(fn, component, vr, n, values, base, src, nogil)", 2);
}

static PyObject *get_into(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return values_call(args, nargs, "get_into(fn, component, vr, n, values, base, dst, nogil)", 3);
}

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "step(fn, component, t, h, nogil)");
        return NULL;
    }
    void *p[2];
    if (addresses(args, 2, p)) return NULL;
    const double t = PyFloat_AsDouble(args[2]), h = PyFloat_AsDouble(args[3]);
    const int nogil = PyObject_IsTrue(args[4]);
    if (PyErr_Occurred()) return NULL;
    step_fn f = (step_fn)p[0];
    int status;
    if (nogil) {
        Py_BEGIN_ALLOW_THREADS
        status = f(p[1], t, h, 1);
        Py_END_ALLOW_THREADS
    } else {
        status = f(p[1], t, h, 1);
    }
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromLong(status);
}

/* ---- programs: the calls of a whole base step in one call from Python ---- */
enum { OP_STEP, OP_GET_FINITE, OP_GET_INTO, OP_SET_FROM, OP_KINDS };

typedef struct {
    int kind, nogil;
    void *fn, *component;
    const unsigned int *vr;
    size_t n;
    double *values, *base;
    const Py_ssize_t *index;
} op_t;

typedef struct {
    Py_ssize_t n;
    op_t ops[1];
} program_t;

static const char PROGRAM[] = "cosim._fmicall.program";

static void program_free(PyObject *capsule) { PyMem_Free(PyCapsule_GetPointer(capsule, PROGRAM)); }

static PyObject *program(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 1 || !PyTuple_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "program(ops): expected a tuple of calls");
        return NULL;
    }
    const Py_ssize_t n = PyTuple_Size(args[0]);
    program_t *p = PyMem_Malloc(sizeof(program_t) + (size_t)(n > 0 ? n - 1 : 0) * sizeof(op_t));
    if (p == NULL) return PyErr_NoMemory();
    p->n = n;
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *t = PyTuple_GetItem(args[0], k);
        if (t == NULL || !PyTuple_Check(t) || PyTuple_Size(t) != 9) {
            PyErr_Format(PyExc_TypeError, "program(ops): call %zd: expected a tuple of 9 ints "
                         "(kind, fn, component, vr, n, values, base, index, nogil)", k);
            PyMem_Free(p);
            return NULL;
        }
        void *a[9];
        for (int i = 0; i < 9; i++) {
            a[i] = PyLong_AsVoidPtr(PyTuple_GetItem(t, i));
            if (a[i] == NULL && PyErr_Occurred()) {
                PyMem_Free(p);
                return NULL;
            }
        }
        op_t *o = &p->ops[k];
        o->kind = (int)(size_t)a[0];
        o->fn = a[1];
        o->component = a[2];
        o->vr = a[3];
        o->n = (size_t)a[4];
        o->values = a[5];
        o->base = a[6];
        o->index = a[7];
        o->nogil = a[8] != NULL;
        const int gathered = o->kind == OP_GET_INTO || o->kind == OP_SET_FROM;
        const char *bad = NULL;
        if ((size_t)a[0] >= OP_KINDS) bad = "kind: expected 0 (step), 1 (get_finite), 2 (get_into) or 3 (set_from)";
        else if (o->fn == NULL || o->component == NULL) bad = "fn and component: expected addresses, not 0";
        else if (o->kind != OP_STEP && o->n > 0 && (o->vr == NULL || o->values == NULL
                                                   || (gathered && (o->base == NULL || o->index == NULL))))
            bad = "vr, values (and base, index): expected addresses, not 0";
        if (bad != NULL) {
            PyErr_Format(PyExc_ValueError, "program(ops): call %zd: %s", k, bad);
            PyMem_Free(p);
            return NULL;
        }
    }
    PyObject *capsule = PyCapsule_New(p, PROGRAM, program_free);
    if (capsule == NULL) PyMem_Free(p);
    return capsule;
}

static int run_op(const op_t *o, double t, double h)
{
    if (o->kind == OP_STEP) return ((step_fn)o->fn)(o->component, t, h, 1);
    if (o->kind == OP_SET_FROM) {
        for (size_t i = 0; i < o->n; i++) o->values[i] = o->base[o->index[i]];
    }
    return ((values_fn)o->fn)(o->component, o->vr, o->n, o->values);
}

static PyObject *run(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "run(program, t, h)");
        return NULL;
    }
    const program_t *p = PyCapsule_GetPointer(args[0], PROGRAM);
    if (p == NULL) return NULL;
    const double t = PyFloat_AsDouble(args[1]), h = PyFloat_AsDouble(args[2]);
    if (PyErr_Occurred()) return NULL;
    for (Py_ssize_t k = 0; k < p->n; k++) {
        const op_t *o = &p->ops[k];
        int status;
        if (o->nogil) {
            Py_BEGIN_ALLOW_THREADS
            status = run_op(o, t, h);
            Py_END_ALLOW_THREADS
        } else {
            status = run_op(o, t, h);
        }
        if (PyErr_Occurred()) return NULL;
        if (status <= 1 && o->kind == OP_GET_INTO) {
            for (size_t i = 0; i < o->n; i++) o->base[o->index[i]] = o->values[i];
        }
        if (status <= 1 && (o->kind == OP_GET_FINITE || o->kind == OP_GET_INTO) && !all_finite(o->values, o->n))
            status = -1;
        if (status > 1 || status < 0) return Py_BuildValue("(ni)", k, status);
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"get", (PyCFunction)(void (*)(void))get, METH_FASTCALL, "fmi2GetReal"},
    {"get_finite", (PyCFunction)(void (*)(void))get_finite, METH_FASTCALL, "fmi2GetReal, then a finite check"},
    {"set", (PyCFunction)(void (*)(void))set, METH_FASTCALL, "fmi2SetReal"},
    {"set_from", (PyCFunction)(void (*)(void))set_from, METH_FASTCALL, "a gather, then fmi2SetReal"},
    {"get_into", (PyCFunction)(void (*)(void))get_into, METH_FASTCALL, "fmi2GetReal, a scatter, then a finite check"},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "fmi2DoStep"},
    {"program", (PyCFunction)(void (*)(void))program, METH_FASTCALL, "the calls of a base step, made once"},
    {"run", (PyCFunction)(void (*)(void))run, METH_FASTCALL, "the calls of a program, in order"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fmicall", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fmicall(void) { return PyModule_Create(&module); }
