/* The controller's elementwise array steps in C (fmus/gndsc_controller/rbf.py and gndsc.py): each
 * function does, element by element, the IEEE operations of the numpy statements it replaces, in
 * their order, so the results are the same to the bit. The exponentials and the dot products stay
 * numpy's. Built with -ffp-contract=off (no fused multiply-add): see setup.py.
 *
 * factors(values, where, c, nk, out)          out[i] = ((values[where[i]] - c[i])^2) * nk[i]
 * gather(out, e, idx)                          out[j] = e[idx[0][j]] * e[idx[1][j]] * ... (left to right)
 * rates(out, theta, w, d, g, n1, k1, k3)       out[i] = (theta[i] k + d[i] w[i]) g[i], k = k1 below n1, else k3
 * euler(out, s, dw, h, head)                   out = s with out[:W] = head, out[W + i] = s[W + i] + h dw[i]
 *
 * Arrays are C-contiguous numpy arrays (float64; indices intp); every index is checked.
 */
#define Py_LIMITED_API 0x030B0000
#include <Python.h>
#include <string.h>

typedef struct {
    Py_buffer view;
    Py_ssize_t n;
    int held;
} Arr;

static int take(PyObject *obj, Arr *a, int writable, char kind, const char *what)
{
    a->held = 0;
    if (PyObject_GetBuffer(obj, &a->view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
        return -1;
    }
    a->held = 1;
    const char *f = a->view.format ? a->view.format : "B";
    if (f[0] == '=' || f[0] == '@' || f[0] == '<') f++;
    int ok = a->view.itemsize == 8 && f[1] == '\0' &&
             (kind == 'd' ? f[0] == 'd' : (f[0] == 'l' || f[0] == 'q' || f[0] == 'n'));
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous %s array", what,
                     kind == 'd' ? "float64" : "intp");
        PyBuffer_Release(&a->view);
        a->held = 0;
        return -1;
    }
    a->n = a->view.len / 8;
    return 0;
}

static void release(Arr *a, int n)
{
    for (int i = 0; i < n; i++) {
        if (a[i].held) PyBuffer_Release(&a[i].view);
    }
}

#define D(a) ((double *)(a).view.buf)
#define I(a) ((Py_ssize_t *)(a).view.buf)

static PyObject *factors(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5 || !PyTuple_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "factors(values: tuple, where, c, nk, out)");
        return NULL;
    }
    Py_ssize_t nv = PyTuple_Size(args[0]);
    double v[16];
    if (nv > 16) {
        PyErr_SetString(PyExc_ValueError, "factors(): at most 16 values");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < nv; i++) {
        v[i] = PyFloat_AsDouble(PyTuple_GetItem(args[0], i));
    }
    if (PyErr_Occurred()) return NULL;
    Arr a[4];
    memset(a, 0, sizeof a);
    if (take(args[1], &a[0], 0, 'i', "where") || take(args[2], &a[1], 0, 'd', "c") ||
        take(args[3], &a[2], 0, 'd', "nk") || take(args[4], &a[3], 1, 'd', "out")) {
        release(a, 4);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n || a[3].n != n) {
        release(a, 4);
        PyErr_SetString(PyExc_ValueError, "factors(): where, c, nk and out must have one length");
        return NULL;
    }
    const Py_ssize_t *where = I(a[0]);
    const double *c = D(a[1]), *nk = D(a[2]);
    double *out = D(a[3]);
    for (Py_ssize_t i = 0; i < n; i++) {
        if (where[i] < 0 || where[i] >= nv) {
            release(a, 4);
            PyErr_SetString(PyExc_IndexError, "factors(): an index of where is out of range");
            return NULL;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double t = v[where[i]] - c[i];
        t = t * t;
        out[i] = t * nk[i];
    }
    release(a, 4);
    Py_RETURN_NONE;
}

static PyObject *gather(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3 || !PyTuple_Check(args[2]) || PyTuple_Size(args[2]) < 1 || PyTuple_Size(args[2]) > 8) {
        PyErr_SetString(PyExc_TypeError, "gather(out, e, idx: tuple of 1 to 8 index arrays)");
        return NULL;
    }
    Py_ssize_t k = PyTuple_Size(args[2]);
    Arr a[10];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "e")) {
        release(a, 2);
        return NULL;
    }
    Py_ssize_t n = a[0].n, ne = a[1].n;
    for (Py_ssize_t j = 0; j < k; j++) {
        if (take(PyTuple_GetItem(args[2], j), &a[2 + j], 0, 'i', "idx")) {
            release(a, 2 + (int)k);
            return NULL;
        }
        const Py_ssize_t *ix = I(a[2 + j]);
        int bad = a[2 + j].n != n;
        for (Py_ssize_t i = 0; i < n && !bad; i++) bad = ix[i] < 0 || ix[i] >= ne;
        if (bad) {
            release(a, 2 + (int)k);
            PyErr_SetString(PyExc_IndexError, "gather(): an index array is out of range or of another length");
            return NULL;
        }
    }
    double *out = D(a[0]);
    const double *e = D(a[1]);
    const Py_ssize_t *ix0 = I(a[2]);
    for (Py_ssize_t i = 0; i < n; i++) out[i] = e[ix0[i]];
    for (Py_ssize_t j = 1; j < k; j++) {
        const Py_ssize_t *ix = I(a[2 + j]);
        for (Py_ssize_t i = 0; i < n; i++) out[i] = out[i] * e[ix[i]];
    }
    release(a, 2 + (int)k);
    Py_RETURN_NONE;
}

static PyObject *rates(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "rates(out, theta, w, d, g, n1, k1, k3)");
        return NULL;
    }
    Py_ssize_t n1 = PyLong_AsSsize_t(args[5]);
    double k1 = PyFloat_AsDouble(args[6]), k3 = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred()) return NULL;
    Arr a[5];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "theta") ||
        take(args[2], &a[2], 0, 'd', "w") || take(args[3], &a[3], 0, 'd', "d") ||
        take(args[4], &a[4], 0, 'd', "g")) {
        release(a, 5);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n || a[3].n != n || a[4].n != n || n1 < 0 || n1 > n) {
        release(a, 5);
        PyErr_SetString(PyExc_ValueError, "rates(): arrays of one length and 0 <= n1 <= that length expected");
        return NULL;
    }
    double *out = D(a[0]);
    const double *th = D(a[1]), *w = D(a[2]), *d = D(a[3]), *g = D(a[4]);
    for (Py_ssize_t i = 0; i < n; i++) {
        const double kk = i < n1 ? k1 : k3;
        const double t = th[i] * kk;
        const double u = d[i] * w[i];
        out[i] = (t + u) * g[i];
    }
    release(a, 5);
    Py_RETURN_NONE;
}

static PyObject *euler(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5 || !PyTuple_Check(args[4])) {
        PyErr_SetString(PyExc_TypeError, "euler(out, s, dw, h, head: tuple)");
        return NULL;
    }
    double h = PyFloat_AsDouble(args[3]);
    Py_ssize_t W = PyTuple_Size(args[4]);
    if (PyErr_Occurred()) return NULL;
    Arr a[3];
    memset(a, 0, sizeof a);
    if (take(args[0], &a[0], 1, 'd', "out") || take(args[1], &a[1], 0, 'd', "s") ||
        take(args[2], &a[2], 0, 'd', "dw")) {
        release(a, 3);
        return NULL;
    }
    Py_ssize_t n = a[0].n;
    if (a[1].n != n || a[2].n != n - W || W > n) {
        release(a, 3);
        PyErr_SetString(PyExc_ValueError, "euler(): out and s of one length, dw of that length less len(head)");
        return NULL;
    }
    double *out = D(a[0]);
    const double *s = D(a[1]), *dw = D(a[2]);
    for (Py_ssize_t i = 0; i < W; i++) {
        out[i] = PyFloat_AsDouble(PyTuple_GetItem(args[4], i));
    }
    if (PyErr_Occurred()) {
        release(a, 3);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n - W; i++) {
        const double step = h * dw[i];
        out[W + i] = s[W + i] + step;
    }
    release(a, 3);
    Py_RETURN_NONE;
}

/* ---- the indirect design's laws (gndsc.py, Gndsc.evaluate, design 1), around numpy's exp ----
 * indirect_law(K, where, c, nk, idx, n1, dw_d, dw_g, d, theta, ddot, dgemv) -> law
 *     checks and copies the constants once: K in the order of enum K below (gndsc.LAW_CONSTANTS),
 *     the RBF factors (where, c, nk, as factors()), the gathers idx (as gather()), the rates' n1, d
 *     and g (as rates()); holds the caller's scratch arrays d (exponents, then exp in place) and theta;
 *     ddot, dgemv: the addresses of the cblas_ddot and cblas_dgemv numpy's dot calls (kernels.numpy_blas).
 * indirect_pre(law, s, y) -> bool        the laws up to the RBF inputs and d = their factors'
 *     exponents. False where Python would raise or a value is not finite: the caller runs the Python code.
 * indirect_post(law, s, dw) -> tuple of 20 floats or None
 *     after the caller's np.exp(d, out=d): theta from d, the NN terms (numpy's dot: 0.0 + ddot), the
 *     laws from there on and the rates into dw: (delta_e, h_r, e_h, gamma_d, gammadot_d, x1t, x2c, x2t,
 *     x3c, x3t, xdot2d, xdot3d, m1, m3, u1N, u3N, u1r, u3r, dWg1, dWg3); None as above.
 * indirect_norms(law, s) -> (norm of w1, norm of w3)   math.sqrt(w.dot(w)) of Gndsc.norms
 * indirect_advance(law, out, s, dw, h, h_cmd, hold, e_h, x2c, x3c, dWg1, dWg3)
 *     Gndsc.advance of the indirect design (no limit holding anything): out = the state after h;
 *     hold = the prefilter's Ad (3x3, row by row), Bd (3), exp(-h/alpha2), exp(-h/alpha3).
 * Every operation is Python's, in its order: math.exp, sin, tanh, sqrt and float ** are libm's exp,
 * sin, tanh, sqrt and pow, as in CPython's math module and float type.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

typedef double (*ddot_fn)(int64_t n, const double *x, int64_t incx, const double *y, int64_t incy);
typedef void (*dgemv_fn)(int order, int trans, int64_t m, int64_t n, double alpha, const double *a, int64_t lda,
                         const double *x, int64_t incx, double beta, double *y, int64_t incy);

enum K {
    K_HALF_RHO0, K_H0_REF, K_HS, K_S, K_M, K_G, K_CBAR, K_IYY, K_ABS_ZT, K_ABS_CL_0, K_ABS_CL_A,
    K_ABS_CM_A2, K_ABS_CM_A, K_ABS_CM_0, K_TB3, K_TB2, K_TB1, K_TB0, K_MARGIN, K_NEG_KH, K_KH, K_NEG_KI,
    K_KI, K_W1S, K_W1D, K_W2S, K_W2D, K_W3S, K_W3D, K_K1, K_K2, K_K3, K_W1, K_W3, K_GAMMA_G, K_DELTA_G,
    K_ALPHA2, K_ALPHA3, K_SWITCHING, K_R1, K_R2, K_R1S, K_R2S, K_SPREAD, K_B, K_WG1_LO, K_WG1_HI, K_WG3_LO,
    K_WG3_HI, K_COUNT
};
/* what indirect_pre leaves for indirect_post */
enum SCR { S_V, S_X2, S_X3, S_H_R, S_E_H, S_GAMMA_D, S_GAMMADOT_D, S_X1T, S_QS, S_F1U, S_F3U, S_B1, S_B2,
           S_B3, S_COUNT };

typedef struct {
    double k[K_COUNT], scr[S_COUNT];
    Py_ssize_t nd, nt, ng, n1;       /* factors, basis entries, gathers, step-1 weights */
    Py_ssize_t *where, *idx;         /* nd; ng * nt */
    double *c, *nk, *dw_d, *dw_g;    /* nd, nd, nt, nt */
    Arr d, theta;                    /* the caller's scratch arrays, held */
    int pre_ok;                      /* indirect_pre ran and succeeded since the last post */
    ddot_fn ddot;                    /* numpy's BLAS dot (ILP64 cblas_ddot) */
    dgemv_fn dgemv;                  /* numpy's BLAS matrix-vector product (ILP64 cblas_dgemv) */
} Law;

static const char LAW[] = "hfv_cosim.indirect_law";

static void law_release(Law *L)
{
    release(&L->d, 1);
    release(&L->theta, 1);
    free(L->where);
    free(L->idx);
    free(L->c);
    free(L->nk);
    free(L->dw_d);
    free(L->dw_g);
    free(L);
}

static void law_free(PyObject *capsule)
{
    Law *L = (Law *)PyCapsule_GetPointer(capsule, LAW);
    if (L != NULL) law_release(L);
}

static Law *law_of(PyObject *obj)
{
    return (Law *)PyCapsule_GetPointer(obj, LAW); /* sets an error for anything else */
}

static void *copy_of(const void *src, Py_ssize_t n, size_t size)
{
    void *p = malloc((size_t)(n > 0 ? n : 1) * size);
    if (p == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    memcpy(p, src, (size_t)n * size);
    return p;
}

static PyObject *indirect_law(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 12 || !PyTuple_Check(args[4]) || PyTuple_Size(args[4]) < 1 || PyTuple_Size(args[4]) > 8) {
        PyErr_SetString(PyExc_TypeError, "indirect_law(K, where, c, nk, idx: tuple of 1 to 8 index arrays, n1, "
                        "dw_d, dw_g, d, theta, ddot, dgemv)");
        return NULL;
    }
    const Py_ssize_t ng = PyTuple_Size(args[4]), n1 = PyLong_AsSsize_t(args[5]);
    void *ddot = PyLong_AsVoidPtr(args[10]), *dgemv = PyLong_AsVoidPtr(args[11]);
    if (PyErr_Occurred()) return NULL;
    if (ddot == NULL || dgemv == NULL) {
        PyErr_SetString(PyExc_ValueError, "indirect_law(): ddot, dgemv: expected the addresses of numpy's "
                        "cblas_ddot and cblas_dgemv");
        return NULL;
    }
    Law *L = (Law *)calloc(1, sizeof(Law));
    if (L == NULL) return PyErr_NoMemory();
    Arr a[6 + 8];
    memset(a, 0, sizeof a);
    const int na = 6 + (int)ng;
    PyObject *capsule;
    if (take(args[0], &a[0], 0, 'd', "K") || take(args[1], &a[1], 0, 'i', "where") ||
        take(args[2], &a[2], 0, 'd', "c") || take(args[3], &a[3], 0, 'd', "nk") ||
        take(args[6], &a[4], 0, 'd', "dw_d") || take(args[7], &a[5], 0, 'd', "dw_g") ||
        take(args[8], &L->d, 1, 'd', "d") || take(args[9], &L->theta, 1, 'd', "theta")) {
        goto fail;
    }
    for (Py_ssize_t j = 0; j < ng; j++) {
        if (take(PyTuple_GetItem(args[4], j), &a[6 + j], 0, 'i', "idx")) goto fail;
    }
    L->nd = a[1].n;
    L->nt = L->theta.n;
    L->ng = ng;
    L->n1 = n1;
    L->ddot = (ddot_fn)ddot;
    L->dgemv = (dgemv_fn)dgemv;
    int ok = a[0].n == K_COUNT && a[2].n == L->nd && a[3].n == L->nd && L->d.n == L->nd && a[4].n == L->nt &&
             a[5].n == L->nt && n1 >= 0 && n1 <= L->nt;
    for (Py_ssize_t i = 0; i < L->nd && ok; i++) ok = I(a[1])[i] >= 0 && I(a[1])[i] < 3;
    for (Py_ssize_t j = 0; j < ng && ok; j++) {
        ok = a[6 + j].n == L->nt;
        for (Py_ssize_t i = 0; i < L->nt && ok; i++) ok = I(a[6 + j])[i] >= 0 && I(a[6 + j])[i] < L->nd;
    }
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "indirect_law(): expected %d constants K; where (indices < 3), c, nk and d "
                     "of one length; index arrays (indices into d), dw_d and dw_g of theta's length; "
                     "0 <= n1 <= that length", (int)K_COUNT);
        goto fail;
    }
    memcpy(L->k, D(a[0]), sizeof L->k);
    if (!(L->where = copy_of(I(a[1]), L->nd, sizeof(Py_ssize_t))) || !(L->c = copy_of(D(a[2]), L->nd, sizeof(double))) ||
        !(L->nk = copy_of(D(a[3]), L->nd, sizeof(double))) || !(L->dw_d = copy_of(D(a[4]), L->nt, sizeof(double))) ||
        !(L->dw_g = copy_of(D(a[5]), L->nt, sizeof(double)))) {
        goto fail;
    }
    if (!(L->idx = (Py_ssize_t *)malloc((size_t)(ng * L->nt > 0 ? ng * L->nt : 1) * sizeof(Py_ssize_t)))) {
        PyErr_NoMemory();
        goto fail;
    }
    for (Py_ssize_t j = 0; j < ng; j++) memcpy(L->idx + j * L->nt, I(a[6 + j]), (size_t)L->nt * sizeof(Py_ssize_t));
    release(a, na);
    capsule = PyCapsule_New(L, LAW, law_free);
    if (capsule == NULL) law_release(L);
    return capsule;
fail:
    release(a, na);
    law_release(L);
    return NULL;
}

/* a / b, with ok cleared where Python raises ZeroDivisionError */
static double quot(double a, double b, int *ok)
{
    if (b == 0.0) *ok = 0;
    return a / b;
}

/* float ** float for a base >= 0 (else: not the case here, ok cleared) */
static double power(double x, double y, int *ok)
{
    if (!(x >= 0.0)) *ok = 0;
    return pow(x, y);
}

/* switching.switch_function(r1, r2, spread, b)(x) */
static double switch_B(const double *k, double x, int *ok)
{
    const double ax = fabs(x);
    if (ax <= k[K_R1]) return 1.0;
    if (ax >= k[K_R2]) return 0.0;
    const double num = -power(x * x - k[K_R1S], k[K_B], ok);
    const double den = k[K_SPREAD] * power(k[K_R2S] - x * x, k[K_B], ok);
    return exp(quot(num, den, ok));
}

/* s as a float64 array of 10 + nt entries, held in *a */
static int state_of(PyObject *obj, Arr *a, const Law *L)
{
    if (take(obj, a, 0, 'd', "s")) return -1;
    if (a->n != 10 + L->nt) {
        release(a, 1);
        PyErr_Format(PyExc_ValueError, "s: expected %zd entries", 10 + L->nt);
        return -1;
    }
    return 0;
}

static PyObject *indirect_pre(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3 || !PyTuple_Check(args[2]) || PyTuple_Size(args[2]) != 5) {
        PyErr_SetString(PyExc_TypeError, "indirect_pre(law, s, y: tuple of 5 floats)");
        return NULL;
    }
    Law *L = law_of(args[0]);
    if (L == NULL) return NULL;
    L->pre_ok = 0;
    double y[5];
    for (int i = 0; i < 5; i++) y[i] = PyFloat_AsDouble(PyTuple_GetItem(args[2], i));
    if (PyErr_Occurred()) return NULL;
    Arr sa;
    if (state_of(args[1], &sa, L)) return NULL;
    const double *k = L->k, *s = D(sa);
    int ok = 1;
    for (int i = 0; i < K_COUNT; i++) ok &= isfinite(k[i]) != 0;
    for (int i = 0; i < 10; i++) ok &= isfinite(s[i]) != 0;
    for (int i = 0; i < 5; i++) ok &= isfinite(y[i]) != 0;
    if (!ok) {
        release(&sa, 1);
        Py_RETURN_FALSE;
    }
    const double h_r = s[0], hdot_r = s[1], hddot_r = s[2], int_e_h = s[3];
    release(&sa, 1);
    const double V = y[0], h = y[1], x1 = y[2], x2 = y[3], x3 = y[4];
    const double qbar = k[K_HALF_RHO0] * exp(quot(-(h - k[K_H0_REF]), k[K_HS], &ok)) * V * V;
    const double qS = qbar * k[K_S];
    ok &= isfinite(qbar) != 0;
    const double e_h = h - h_r;
    const double gamma_d = quot(k[K_NEG_KH] * e_h - k[K_KI] * int_e_h + hdot_r, V, &ok);
    const double gammadot_d = quot(k[K_NEG_KI] * e_h - k[K_KH] * (V * sin(x1) - hdot_r) + hddot_r, V, &ok);
    const double xb[3] = {quot(2.0 * x1 - k[K_W1S], k[K_W1D], &ok), quot(2.0 * x2 - k[K_W2S], k[K_W2D], &ok),
                          quot(2.0 * x3 - k[K_W3S], k[K_W3D], &ok)};
    const double x1t = x1 - gamma_d;
    const double alpha = x2 - x1;
    const double f1U = k[K_MARGIN] * (quot(qS * (k[K_ABS_CL_0] + k[K_ABS_CL_A] * fabs(x1)), k[K_M] * V, &ok)
                                      + quot(k[K_G], V, &ok));
    const double aa = fabs(alpha);
    const double tb = k[K_TB3] * power(aa, 3.0, &ok) + k[K_TB2] * power(aa, 2.0, &ok) + k[K_TB1] * aa + k[K_TB0];
    const double m0 = qS * k[K_CBAR] * (k[K_ABS_CM_A2] * aa * aa + k[K_ABS_CM_A] * aa + k[K_ABS_CM_0]);
    const double f3U = quot(k[K_MARGIN] * (k[K_ABS_ZT] * tb + m0), k[K_IYY], &ok);
    const int sw = k[K_SWITCHING] != 0.0;
    const double B1 = sw ? switch_B(k, xb[0], &ok) : 1.0;
    const double B2 = sw ? switch_B(k, xb[1], &ok) : 1.0;
    const double B3 = sw ? switch_B(k, xb[2], &ok) : 1.0;
    const double out[S_COUNT] = {V, x2, x3, h_r, e_h, gamma_d, gammadot_d, x1t, qS, f1U, f3U, B1, B2, B3};
    for (int i = 0; i < S_COUNT; i++) {
        ok &= isfinite(out[i]) != 0;
        L->scr[i] = out[i];
    }
    for (int i = 0; i < 3; i++) ok &= isfinite(xb[i]) != 0;
    double *d = D(L->d);
    for (Py_ssize_t i = 0; i < L->nd; i++) {
        double t = xb[L->where[i]] - L->c[i];
        t = t * t;
        d[i] = t * L->nk[i];
    }
    L->pre_ok = ok;
    return PyBool_FromLong(ok);
}

static PyObject *indirect_post(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "indirect_post(law, s, dw)");
        return NULL;
    }
    Law *L = law_of(args[0]);
    if (L == NULL) return NULL;
    if (!L->pre_ok) {
        PyErr_SetString(PyExc_RuntimeError, "indirect_post(): indirect_pre did not succeed before");
        return NULL;
    }
    L->pre_ok = 0;
    Arr a[2];
    memset(a, 0, sizeof a);
    if (state_of(args[1], &a[0], L)) return NULL;
    if (take(args[2], &a[1], 1, 'd', "dw") || a[1].n != L->nt) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "dw: expected theta's length");
        release(a, 2);
        return NULL;
    }
    const double *k = L->k, *s = D(a[0]), *q = L->scr, *e = D(L->d);
    double *dw = D(a[1]), *th = D(L->theta);
    const Py_ssize_t n = L->nt, n1 = L->n1;
    /* RbfStack.early's products of the factors, then the NN terms float(w1.dot(th1)), float(w3.dot(th3)) */
    for (Py_ssize_t i = 0; i < n; i++) th[i] = e[L->idx[i]];
    for (Py_ssize_t j = 1; j < L->ng; j++) {
        const Py_ssize_t *ix = L->idx + j * n;
        for (Py_ssize_t i = 0; i < n; i++) th[i] = th[i] * e[ix[i]];
    }
    const double u1N = 0.0 + L->ddot(n1, s + 10, 1, th, 1);
    const double u3N = 0.0 + L->ddot(n - n1, s + 10 + n1, 1, th + n1, 1);
    int ok = isfinite(u1N) && isfinite(u3N);
    const double x2d = s[4], x3d = s[5], Wg1 = s[6], Wg3 = s[7];
    const double V = q[S_V], x2 = q[S_X2], x3 = q[S_X3], x1t = q[S_X1T], qS = q[S_QS];
    const double f1U = q[S_F1U], f3U = q[S_F3U], gammadot_d = q[S_GAMMADOT_D];
    const int sw = k[K_SWITCHING] != 0.0;
    const double m1 = sw ? 1.0 * q[S_B1] : 1.0;
    const double u1r = f1U * tanh(quot(x1t * f1U, k[K_W1], &ok));
    const double theta_g1 = quot(qS, V, &ok);
    const double g1_hat = Wg1 * theta_g1;
    const double x2c = quot(-k[K_K1] * x1t + gammadot_d - m1 * u1N - (1.0 - m1) * u1r, g1_hat, &ok);
    const double dWg1 = k[K_GAMMA_G] * (theta_g1 * x1t * x2c - k[K_DELTA_G] * Wg1);
    const double xdot2d = quot(x2c - x2d, k[K_ALPHA2], &ok);
    const double x2t = x2 - x2d;
    const double x3c = -k[K_K2] * x2t + xdot2d;
    const double xdot3d = quot(x3c - x3d, k[K_ALPHA3], &ok);
    const double x3t = x3 - x3d;
    const double m3 = sw ? 1.0 * q[S_B1] * q[S_B2] * q[S_B3] : 1.0;
    const double u3r = f3U * tanh(quot(x3t * f3U, k[K_W3], &ok));
    const double theta_g3 = qS;
    const double g3_hat = Wg3 * theta_g3;
    const double u = quot(-k[K_K3] * x3t + xdot3d - m3 * u3N - (1.0 - m3) * u3r, g3_hat, &ok);
    const double k1 = x1t * m1, k3 = x3t * m3;
    const double *w = s + 10;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double kk = i < n1 ? k1 : k3;
        const double t = th[i] * kk;
        const double v = L->dw_d[i] * w[i];
        dw[i] = (t + v) * L->dw_g[i];
    }
    release(a, 2);
    const double dWg3 = k[K_GAMMA_G] * (theta_g3 * x3t * u - k[K_DELTA_G] * Wg3);
    const double r[20] = {u, q[S_H_R], q[S_E_H], q[S_GAMMA_D], gammadot_d, x1t, x2c, x2t, x3c, x3t, xdot2d, xdot3d,
                          m1, m3, u1N, u3N, u1r, u3r, dWg1, dWg3};
    for (int i = 0; i < 20; i++) ok &= isfinite(r[i]) != 0;
    if (!ok) Py_RETURN_NONE;
    PyObject *t = PyTuple_New(20);
    if (t == NULL) return NULL;
    for (int i = 0; i < 20; i++) {
        PyObject *f = PyFloat_FromDouble(r[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SetItem(t, i, f);
    }
    return t;
}

static PyObject *indirect_norms(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "indirect_norms(law, s)");
        return NULL;
    }
    Law *L = law_of(args[0]);
    if (L == NULL) return NULL;
    Arr sa;
    if (state_of(args[1], &sa, L)) return NULL;
    const double *w = D(sa) + 10;
    const double n1 = sqrt(0.0 + L->ddot(L->n1, w, 1, w, 1));
    const double n3 = sqrt(0.0 + L->ddot(L->nt - L->n1, w + L->n1, 1, w + L->n1, 1));
    release(&sa, 1);
    return Py_BuildValue("(dd)", n1, n3);
}

/* gndsc.proj, gndsc.project: min(max(p + h proj, lo), hi) as Python's min and max pick */
static double project(double p, double tau, double h, double lo, double hi)
{
    const double r = (lo < p && p < hi) || (p <= lo && tau >= 0.0) || (p >= hi && tau <= 0.0) ? tau : 0.0;
    const double x = p + h * r;
    const double m = lo > x ? lo : x;
    return hi < m ? hi : m;
}

static PyObject *indirect_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "indirect_advance(law, out, s, dw, h, h_cmd, hold, e_h, x2c, x3c, dWg1, dWg3)");
        return NULL;
    }
    Law *L = law_of(args[0]);
    if (L == NULL) return NULL;
    double v[7];
    static const int at[7] = {4, 5, 7, 8, 9, 10, 11}; /* h, h_cmd, e_h, x2c, x3c, dWg1, dWg3 */
    for (int i = 0; i < 7; i++) v[i] = PyFloat_AsDouble(args[at[i]]);
    if (PyErr_Occurred()) return NULL;
    const double h = v[0], h_cmd = v[1], e_h = v[2], x2c = v[3], x3c = v[4], dWg1 = v[5], dWg3 = v[6];
    Arr a[4];
    memset(a, 0, sizeof a);
    if (take(args[1], &a[0], 1, 'd', "out") || state_of(args[2], &a[1], L) || take(args[3], &a[2], 0, 'd', "dw") ||
        take(args[6], &a[3], 0, 'd', "hold")) {
        release(a, 4);
        return NULL;
    }
    if (a[0].n != a[1].n || a[2].n != L->nt || a[3].n != 14) {
        release(a, 4);
        PyErr_SetString(PyExc_ValueError, "indirect_advance(): out of s's length, dw of the weights' length and "
                        "hold of 14 entries expected");
        return NULL;
    }
    double *out = D(a[0]);
    const double *s = D(a[1]), *dw = D(a[2]), *hd = D(a[3]), *k = L->k;
    /* prefilter.held_step: Ad.dot(state) by numpy's BLAS, then + Bd * command in floats */
    double r[3] = {0.0, 0.0, 0.0};
    L->dgemv(101, 111, 3, 3, 1.0, hd, 3, s, 1, 0.0, r, 1);
    const double head[10] = {r[0] + hd[9] * h_cmd, r[1] + hd[10] * h_cmd, r[2] + hd[11] * h_cmd,
                             s[3] + h * e_h, x2c + (s[4] - x2c) * hd[12], x3c + (s[5] - x3c) * hd[13],
                             project(s[6], dWg1, h, k[K_WG1_LO], k[K_WG1_HI]),
                             project(s[7], dWg3, h, k[K_WG3_LO], k[K_WG3_HI]), s[8], s[9]};
    for (int i = 0; i < 10; i++) out[i] = head[i];
    for (Py_ssize_t i = 0; i < L->nt; i++) {
        const double step = h * dw[i];
        out[10 + i] = s[10 + i] + step;
    }
    release(a, 4);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"factors", (PyCFunction)(void (*)(void))factors, METH_FASTCALL, "the RBF factors' exponents"},
    {"gather", (PyCFunction)(void (*)(void))gather, METH_FASTCALL, "the RBF basis as products of factors"},
    {"rates", (PyCFunction)(void (*)(void))rates, METH_FASTCALL, "the weights' adaptation rates"},
    {"euler", (PyCFunction)(void (*)(void))euler, METH_FASTCALL, "the state after one Euler step of the weights"},
    {"indirect_law", (PyCFunction)(void (*)(void))indirect_law, METH_FASTCALL, "the indirect laws' constants, checked once"},
    {"indirect_pre", (PyCFunction)(void (*)(void))indirect_pre, METH_FASTCALL, "the indirect laws up to the RBF inputs"},
    {"indirect_post", (PyCFunction)(void (*)(void))indirect_post, METH_FASTCALL, "the indirect laws from the NN terms on"},
    {"indirect_norms", (PyCFunction)(void (*)(void))indirect_norms, METH_FASTCALL, "the norms of the NN weights"},
    {"indirect_advance", (PyCFunction)(void (*)(void))indirect_advance, METH_FASTCALL, "the indirect state after a step"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_arrays", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__arrays(void) { return PyModule_Create(&module); }
