/* rig._native: the live estimator's network pass in C, for one reading at a time.
 *
 * At the control loop's size (one reading, networks of a few units) a numpy call costs about as
 * much as the whole network's arithmetic, and a pass is six of them. `Networks` holds the
 * prepared raw-input weights and covariances of one or more single-output networks
 * (rig.mlp.PreparedMLP: `w1b_raw` (h, d+1), `cov_raw` (n_p+1, n_p) with the mean row last,
 * `noise_var`) and the columns each reads from a shared input tuple. `evaluate(values)` returns
 * every network's (output, variance) in scaled output space as one flat tuple, with the
 * arithmetic of PreparedMLP.evaluate:
 *
 *   pre = W [x, 1];  a = tanh(pre);  g = [(1 - a^2) [x, 1] per unit, a, 1]   (h > 0)
 *   g = [x, 1]                                                              (h = 0)
 *   output = mean_row . g;  variance = noise_var + g' C g
 *
 * (the quadratic form over C's upper triangle, the off-diagonals doubled: C is symmetric).
 *
 * The caller checks the inputs (numbers, finite, inside the range) first; a value that is not a
 * number raises TypeError here. Only CPython and the C library: no numpy at run time (the
 * arrays are read through the buffer protocol once, at construction, and copied).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    Py_ssize_t d, h, n_p;
    Py_ssize_t *cols; /* d columns of the shared input tuple */
    double *w;        /* h x (d + 1), row-major */
    double *upper;    /* C's upper triangle by rows, off-diagonals doubled: row r is n_p - r long */
    double *mean;     /* the mean row, n_p */
    double noise_var;
} net_t;

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_nets, n_inputs, max_np, max_d;
    net_t *nets;
    double *z, *g; /* scratch: one network's [x, 1] and gradient */
} NetworksObject;

static void networks_free(NetworksObject *self) {
    if (self->nets) {
        for (Py_ssize_t i = 0; i < self->n_nets; i++) {
            free(self->nets[i].cols);
            free(self->nets[i].w);
            free(self->nets[i].upper);
            free(self->nets[i].mean);
        }
        free(self->nets);
    }
    free(self->z);
    free(self->g);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* A C-contiguous float64 buffer of `rows` x `cols` copied into fresh memory, or NULL with an
 * exception naming `what`. */
static double *copy_matrix(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols, const char *what) {
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    double *out = NULL;
    if (view.format == NULL || strcmp(view.format, "d") != 0 || view.itemsize != 8) {
        PyErr_Format(PyExc_TypeError, "Networks: %s must be contiguous float64", what);
    } else if (view.len != (Py_ssize_t)(rows * cols * 8)) {
        PyErr_Format(PyExc_ValueError, "Networks: %s has %zd values, %zd x %zd expected", what,
                     view.len / 8, rows, cols);
    } else if ((out = malloc((size_t)view.len > 0 ? (size_t)view.len : 1)) == NULL) {
        PyErr_NoMemory();
    } else {
        memcpy(out, view.buf, (size_t)view.len);
    }
    PyBuffer_Release(&view);
    return out;
}

/* Networks(specs, n_inputs): specs is a sequence of (w1b_raw or None, cov_raw, columns,
 * noise_var); None for a linear network (h = 0). */
static int networks_init(NetworksObject *self, PyObject *args, PyObject *kwds) {
    PyObject *specs;
    Py_ssize_t n_inputs;
    static char *kwlist[] = {"specs", "n_inputs", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "On", kwlist, &specs, &n_inputs)) return -1;
    if (self->nets != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Networks: already initialised");
        return -1;
    }
    PyObject *seq = PySequence_Fast(specs, "Networks: specs must be a sequence");
    if (seq == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1) {
        PyErr_SetString(PyExc_ValueError, "Networks: at least one network");
        goto fail;
    }
    self->nets = calloc((size_t)n, sizeof(net_t));
    if (self->nets == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    self->n_nets = n;
    self->n_inputs = n_inputs;
    for (Py_ssize_t i = 0; i < n; i++) {
        net_t *net = &self->nets[i];
        PyObject *w_obj, *cov_obj, *cols_obj;
        double noise_var;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "OOOd", &w_obj, &cov_obj,
                              &cols_obj, &noise_var))
            goto fail;
        PyObject *cols = PySequence_Fast(cols_obj, "Networks: columns must be a sequence");
        if (cols == NULL) goto fail;
        net->d = PySequence_Fast_GET_SIZE(cols);
        net->cols = malloc((size_t)(net->d > 0 ? net->d : 1) * sizeof(Py_ssize_t));
        if (net->cols == NULL) {
            Py_DECREF(cols);
            PyErr_NoMemory();
            goto fail;
        }
        for (Py_ssize_t j = 0; j < net->d; j++) {
            Py_ssize_t c = PyNumber_AsSsize_t(PySequence_Fast_GET_ITEM(cols, j), PyExc_IndexError);
            if (c == -1 && PyErr_Occurred()) {
                Py_DECREF(cols);
                goto fail;
            }
            if (c < 0 || c >= n_inputs) {
                Py_DECREF(cols);
                PyErr_Format(PyExc_ValueError, "Networks: network %zd reads column %zd of %zd",
                             i, c, n_inputs);
                goto fail;
            }
            net->cols[j] = c;
        }
        Py_DECREF(cols);
        if (w_obj == Py_None) {
            net->h = 0;
            net->n_p = net->d + 1;
        } else {
            Py_buffer view;
            if (PyObject_GetBuffer(w_obj, &view, PyBUF_ND) < 0) goto fail;
            int ok = view.ndim == 2 && view.shape[1] == net->d + 1;
            Py_ssize_t h = ok ? view.shape[0] : 0;
            PyBuffer_Release(&view);
            if (!ok || h < 1) {
                PyErr_Format(PyExc_ValueError,
                             "Networks: network %zd's weights must be (h, %zd) with h >= 1", i,
                             net->d + 1);
                goto fail;
            }
            net->h = h;
            net->n_p = h * (net->d + 1) + h + 1;
            if ((net->w = copy_matrix(w_obj, h, net->d + 1, "w1b_raw")) == NULL) goto fail;
        }
        double *cov = copy_matrix(cov_obj, net->n_p + 1, net->n_p, "cov_raw");
        if (cov == NULL) goto fail;
        /* g' C g over the upper triangle: half the products of the square form. */
        const Py_ssize_t n_p = net->n_p;
        net->upper = malloc((size_t)(n_p * (n_p + 1) / 2) * sizeof(double));
        net->mean = malloc((size_t)n_p * sizeof(double));
        if (net->upper == NULL || net->mean == NULL) {
            free(cov);
            PyErr_NoMemory();
            goto fail;
        }
        double *u = net->upper;
        for (Py_ssize_t r = 0; r < n_p; r++) {
            *u++ = cov[r * n_p + r];
            for (Py_ssize_t k = r + 1; k < n_p; k++) *u++ = cov[r * n_p + k] + cov[k * n_p + r];
        }
        memcpy(net->mean, cov + n_p * n_p, (size_t)n_p * sizeof(double));
        free(cov);
        net->noise_var = noise_var;
        if (net->n_p > self->max_np) self->max_np = net->n_p;
        if (net->d > self->max_d) self->max_d = net->d;
    }
    Py_DECREF(seq);
    self->z = malloc((size_t)(self->max_d + 1) * sizeof(double));
    self->g = malloc((size_t)self->max_np * sizeof(double));
    if (self->z == NULL || self->g == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
fail:
    Py_DECREF(seq);
    return -1;
}

/* sum_k row[k] * g[k] in four independent sums (the same association for every call). */
static inline double dot(const double *row, const double *g, Py_ssize_t n) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    Py_ssize_t k = 0;
    for (; k + 4 <= n; k += 4) {
        s0 += row[k] * g[k];
        s1 += row[k + 1] * g[k + 1];
        s2 += row[k + 2] * g[k + 2];
        s3 += row[k + 3] * g[k + 3];
    }
    for (; k < n; k++) s0 += row[k] * g[k];
    return (s0 + s1) + (s2 + s3);
}

static PyObject *networks_evaluate(NetworksObject *self, PyObject *values) {
    PyObject *seq = PySequence_Fast(values, "Networks.evaluate: values must be a sequence");
    if (seq == NULL) return NULL;
    if (PySequence_Fast_GET_SIZE(seq) != self->n_inputs) {
        PyErr_Format(PyExc_ValueError, "Networks.evaluate: %zd values, %zd expected",
                     PySequence_Fast_GET_SIZE(seq), self->n_inputs);
        Py_DECREF(seq);
        return NULL;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    PyObject *result = PyTuple_New(2 * self->n_nets);
    if (result == NULL) {
        Py_DECREF(seq);
        return NULL;
    }
    double *z = self->z, *g = self->g;
    for (Py_ssize_t i = 0; i < self->n_nets; i++) {
        const net_t *net = &self->nets[i];
        const Py_ssize_t d = net->d, h = net->h, n_p = net->n_p, d1 = d + 1;
        for (Py_ssize_t j = 0; j < d; j++) {
            PyObject *v = items[net->cols[j]];
            double x = PyFloat_CheckExact(v) ? PyFloat_AS_DOUBLE(v) : PyFloat_AsDouble(v);
            if (x == -1.0 && PyErr_Occurred()) goto fail;
            z[j] = x;
        }
        z[d] = 1.0;
        if (h == 0) {
            memcpy(g, z, (size_t)d1 * sizeof(double));
        } else {
            for (Py_ssize_t u = 0; u < h; u++) {
                const double *w = net->w + u * d1;
                double pre = 0.0;
                for (Py_ssize_t j = 0; j < d1; j++) pre += w[j] * z[j];
                const double a = tanh(pre), s = 1.0 - a * a;
                double *gu = g + u * d1;
                for (Py_ssize_t j = 0; j < d1; j++) gu[j] = s * z[j];
                g[h * d1 + u] = a;
            }
            g[n_p - 1] = 1.0;
        }
        double quad = 0.0;
        const double *row = net->upper;
        for (Py_ssize_t r = 0; r < n_p; r++) {
            quad += g[r] * dot(row, g + r, n_p - r);
            row += n_p - r;
        }
        const double out = dot(net->mean, g, n_p);
        PyObject *o = PyFloat_FromDouble(out), *q = PyFloat_FromDouble(net->noise_var + quad);
        if (o == NULL || q == NULL) {
            Py_XDECREF(o);
            Py_XDECREF(q);
            goto fail;
        }
        PyTuple_SET_ITEM(result, 2 * i, o);
        PyTuple_SET_ITEM(result, 2 * i + 1, q);
    }
    Py_DECREF(seq);
    return result;
fail:
    Py_DECREF(seq);
    Py_DECREF(result);
    return NULL;
}

static PyObject *networks_len(NetworksObject *self, void *closure) {
    (void)closure;
    return PyLong_FromSsize_t(self->n_nets);
}

static PyMethodDef networks_methods[] = {
    {"evaluate", (PyCFunction)networks_evaluate, METH_O,
     "evaluate(values) -> (output_0, variance_0, output_1, ...), scaled output space"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef networks_getset[] = {
    {"n_networks", (getter)networks_len, NULL, "how many networks", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject NetworksType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig._native.Networks",
    .tp_basicsize = sizeof(NetworksObject),
    .tp_dealloc = (destructor)networks_free,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Networks(specs, n_inputs): prepared single-output networks on a shared input tuple",
    .tp_methods = networks_methods,
    .tp_getset = networks_getset,
    .tp_init = (initproc)networks_init,
    .tp_new = PyType_GenericNew,
};

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT, "_native", "The live estimator's network pass in C.", -1, NULL,
};

PyMODINIT_FUNC PyInit__native(void) {
    if (PyType_Ready(&NetworksType) < 0) return NULL;
    PyObject *m = PyModule_Create(&native_module);
    if (m == NULL) return NULL;
    Py_INCREF(&NetworksType);
    if (PyModule_AddObject(m, "Networks", (PyObject *)&NetworksType) < 0) {
        Py_DECREF(&NetworksType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
