/* rig.estimator._native: the live estimator's network pass and last step in C, one reading at a time.
 *
 * At the control loop's size (one reading, networks of a few units) a numpy call costs about as
 * much as the whole network's arithmetic, and a pass is six of them. `Networks` holds the
 * prepared raw-input weights and covariances of one or more single-output networks
 * (rig.estimator.mlp.PreparedMLP: `w1b_raw` (h, d+1), `cov_raw` (n_p+1, n_p) with the mean row last,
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
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig.estimator._native.Networks",
    .tp_basicsize = sizeof(NetworksObject),
    .tp_dealloc = (destructor)networks_free,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Networks(specs, n_inputs): prepared single-output networks on a shared input tuple",
    .tp_methods = networks_methods,
    .tp_getset = networks_getset,
    .tp_init = (initproc)networks_init,
    .tp_new = PyType_GenericNew,
};

/* ---------------------------------------------------------------------------------------- */
/* Finish: the priors and the last step of the scalar fast path for one or more targets, from */
/* the inputs and the network outputs to the Estimate results (rig.estimator.scalar_path's arithmetic): */
/*                                                                                          */
/*   value = (out + 1) half + y_min;  std = sqrt(var) half          (a network that counts) */
/*   adjusted: value = base + weight value;  std = sqrt((weight std)^2 + shift_var)         */
/*   a session fit (rig.estimator.scalar_path.ScalarFit): the curve and the loop's half-width at the  */
/*   clipped value, two hats each; var = quad + residual_var + std^2                        */

/* Values per knot segment of a session fit, as rig.estimator.scalar_path.ScalarFit folds them: the knot,
 * 1 / spacing, the curve's and the loop's two weights, the curve's, the loop's and their cross
 * quadratic terms (three each). */
#define SEGMENT 15

typedef struct {
    Py_ssize_t ni, bi; /* index of the output in nets_out (-1: none), of the base (-1: 0) */
    double half, y_min, weight, shift_var;
    int adjusted;
    Py_ssize_t n_knots; /* 0: no session fit */
    double *knots, *seg; /* n_knots; (n_knots - 1) x SEGMENT */
    double residual_var;
    double out_lo, out_hi; /* the training labels' range with its margin (+-inf: none) */
} target_t;

static double *copy_floats(PyObject *obj, Py_ssize_t n, Py_ssize_t *n_out, const char *what);

/* A kinematic prior (rig.estimator.scalar_path.ScalarPrior): the total flexion interpolated from each
 * travel's table, their mean, and where read the joints' split (rig.kinematics.JointSpread). */
typedef struct {
    Py_ssize_t pos[4], n_tab;
    int stretch, spread;
    double *grid, *ftab, *etab;
    double lo[3], hi[3], w[3], first[3], lo_total, hi_total;
} prior_t;

static int parse_prior(PyObject *spec, prior_t *p) {
    PyObject *pos, *grid, *ftab, *etab, *spread;
    if (!PyArg_ParseTuple(spec, "OpOOOO", &pos, &p->stretch, &grid, &ftab, &etab, &spread))
        return -1;
    Py_ssize_t n_pos;
    double *dpos = copy_floats(pos, -1, &n_pos, "positions");
    if (dpos == NULL) return -1;
    if (n_pos != (p->stretch ? 4 : 2)) {
        free(dpos);
        PyErr_SetString(PyExc_ValueError, "Finish: a prior reads 2 positions, 4 with stretch");
        return -1;
    }
    for (Py_ssize_t i = 0; i < n_pos; i++) p->pos[i] = (Py_ssize_t)dpos[i];
    free(dpos);
    if ((p->grid = copy_floats(grid, -1, &p->n_tab, "grid")) == NULL) return -1;
    if (p->n_tab < 2) {
        PyErr_SetString(PyExc_ValueError, "Finish: a prior's tables need two points");
        return -1;
    }
    if ((p->ftab = copy_floats(ftab, p->n_tab, NULL, "flexor table")) == NULL) return -1;
    if ((p->etab = copy_floats(etab, p->n_tab, NULL, "extensor table")) == NULL) return -1;
    p->spread = spread != Py_None;
    if (p->spread) {
        PyObject *lo, *hi, *w, *first;
        if (!PyArg_ParseTuple(spread, "OOOOdd", &lo, &hi, &w, &first, &p->lo_total,
                              &p->hi_total))
            return -1;
        PyObject *src[4] = {lo, hi, w, first};
        double *dst[4] = {p->lo, p->hi, p->w, p->first};
        for (int k = 0; k < 4; k++) {
            double *tmp = copy_floats(src[k], 3, NULL, "joint spread");
            if (tmp == NULL) return -1;
            memcpy(dst[k], tmp, 3 * sizeof(double));
            free(tmp);
        }
    }
    return 0;
}

/* np.interp of x on (xp, fp), clamped, as rig.estimator.scalar_path.ScalarPrior.total does it. */
static double interp(double x, const double *xp, const double *fp, Py_ssize_t n) {
    Py_ssize_t a = 0, b = n; /* bisect_right */
    while (a < b) {
        Py_ssize_t mid = (a + b) / 2;
        if (x < xp[mid]) b = mid;
        else a = mid + 1;
    }
    if (a > 0 && a < n) {
        const double x0 = xp[a - 1];
        return fp[a - 1] + (x - x0) * (fp[a] - fp[a - 1]) / (xp[a] - x0);
    }
    return a == 0 ? fp[0] : fp[n - 1];
}

/* The prior's total (and joints) from the input tuple into out[0] (out[1..3]); -1 on error. */
static int prior_values(const prior_t *p, PyObject *const *v, Py_ssize_t n_v, double *out) {
    double x[4];
    const Py_ssize_t n_pos = p->stretch ? 4 : 2;
    for (Py_ssize_t i = 0; i < n_pos; i++) {
        if (p->pos[i] < 0 || p->pos[i] >= n_v) {
            PyErr_SetString(PyExc_IndexError, "finish: a prior reads beyond the values");
            return -1;
        }
        PyObject *o = v[p->pos[i]];
        x[i] = PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
        if (x[i] == -1.0 && PyErr_Occurred()) return -1;
    }
    double f = x[0], e = x[1];
    if (p->stretch) {
        f = f - x[2];
        e = e + x[3];
    }
    const double total = 0.5 * (interp(f, p->ftab, p->grid, p->n_tab) +
                                interp(e, p->etab, p->grid, p->n_tab));
    out[0] = total;
    if (!p->spread) return 0;
    if (total != total) {
        out[1] = out[2] = out[3] = NAN;
        return 0;
    }
    double target = p->lo_total > total ? p->lo_total : total; /* max(total, lo_total) */
    if (p->hi_total < target) target = p->hi_total;
    double remaining = target - (p->lo[0] + p->lo[1] + p->lo[2]);
    double ang[3];
    int fits = 1;
    for (int j = 0; j < 3; j++) {
        ang[j] = p->lo[j] + p->first[j] * remaining;
        fits = fits && ang[j] <= p->hi[j];
    }
    if (!fits) {
        int free_j[3] = {1, 1, 1};
        for (int j = 0; j < 3; j++) ang[j] = p->lo[j];
        for (int round = 0; round < 3; round++) {
            remaining = target - (ang[0] + ang[1] + ang[2]);
            double share[3];
            for (int j = 0; j < 3; j++) share[j] = free_j[j] ? p->w[j] : 0.0;
            const double share_sum = share[0] + share[1] + share[2];
            int over = 0;
            for (int j = 0; j < 3; j++) {
                const double prop =
                    ang[j] + (share_sum > 0 ? share[j] / share_sum : 0.0) * remaining;
                if (prop > p->hi[j]) {
                    ang[j] = p->hi[j];
                    free_j[j] = 0;
                    over = 1;
                } else {
                    ang[j] = prop;
                }
            }
            if (!over) break;
        }
    }
    out[1] = ang[0];
    out[2] = ang[1];
    out[3] = ang[2];
    return 0;
}

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, n_priors, n_bases;
    target_t *t;
    prior_t *priors;
    double *bases; /* per prior: its total, then its three joints if it splits them */
    PyObject *names;  /* tuple of str, or NULL: one target, the Estimate itself */
    PyObject *result; /* the Estimate type (a tuple subclass) */
    PyObject *empty;  /* "" */
} FinishObject;

static void finish_free(FinishObject *self) {
    if (self->t) {
        for (Py_ssize_t i = 0; i < self->n; i++) {
            free(self->t[i].knots);
            free(self->t[i].seg);
        }
        free(self->t);
    }
    if (self->priors) {
        for (Py_ssize_t i = 0; i < self->n_priors; i++) {
            free(self->priors[i].grid);
            free(self->priors[i].ftab);
            free(self->priors[i].etab);
        }
        free(self->priors);
    }
    free(self->bases);
    Py_XDECREF(self->names);
    Py_XDECREF(self->result);
    Py_XDECREF(self->empty);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* A sequence of floats into fresh memory (n expected; -1: any, its length in *n_out). */
static double *copy_floats(PyObject *obj, Py_ssize_t n, Py_ssize_t *n_out, const char *what) {
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL) return NULL;
    Py_ssize_t m = PySequence_Fast_GET_SIZE(seq);
    if (n >= 0 && m != n) {
        PyErr_Format(PyExc_ValueError, "Finish: %s has %zd values, %zd expected", what, m, n);
        Py_DECREF(seq);
        return NULL;
    }
    double *out = malloc((size_t)(m > 0 ? m : 1) * sizeof(double));
    if (out == NULL) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t i = 0; i < m; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            free(out);
            Py_DECREF(seq);
            return NULL;
        }
    }
    Py_DECREF(seq);
    if (n_out) *n_out = m;
    return out;
}

/* Finish(names or None, result_type, priors, specs): priors a sequence of (positions,
 * stretch, grid, flexor table, extensor table, spread or None), spread = (lo[3], hi[3],
 * weights[3], first round[3], lo_total, hi_total); specs per target
 * (ni, bi, half, y_min, adjusted, weight, shift_var, fit or None[, out_lo, out_hi]): an
 * estimate outside [out_lo, out_hi] (or NaN) raises, for the general path to report; bi indexing the priors'
 * values laid out per prior (its total, then its joints if it splits them), fit =
 * (knots, flat segments (n - 1) x SEGMENT, residual_var). */
static int finish_init(FinishObject *self, PyObject *args, PyObject *kwds) {
    PyObject *names, *result, *priors, *specs;
    static char *kwlist[] = {"names", "result_type", "priors", "specs", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOO", kwlist, &names, &result, &priors,
                                     &specs))
        return -1;
    if (self->t != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Finish: already initialised");
        return -1;
    }
    if (!PyType_Check(result) || !PyType_IsSubtype((PyTypeObject *)result, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "Finish: result_type must be a tuple subclass");
        return -1;
    }
    PyObject *pseq = PySequence_Fast(priors, "Finish: priors must be a sequence");
    if (pseq == NULL) return -1;
    self->n_priors = PySequence_Fast_GET_SIZE(pseq);
    self->priors = calloc((size_t)(self->n_priors > 0 ? self->n_priors : 1), sizeof(prior_t));
    if (self->priors == NULL) {
        Py_DECREF(pseq);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < self->n_priors; i++) {
        if (parse_prior(PySequence_Fast_GET_ITEM(pseq, i), &self->priors[i]) < 0) {
            Py_DECREF(pseq);
            return -1;
        }
        self->n_bases += self->priors[i].spread ? 4 : 1;
    }
    Py_DECREF(pseq);
    self->bases = malloc((size_t)(self->n_bases > 0 ? self->n_bases : 1) * sizeof(double));
    if (self->bases == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    PyObject *seq = PySequence_Fast(specs, "Finish: specs must be a sequence");
    if (seq == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (names != Py_None) {
        if (!PyTuple_Check(names) || PyTuple_GET_SIZE(names) != n) {
            PyErr_SetString(PyExc_ValueError, "Finish: names must be a tuple, one per spec");
            goto fail;
        }
    } else if (n != 1) {
        PyErr_SetString(PyExc_ValueError, "Finish: without names, exactly one target");
        goto fail;
    }
    self->t = calloc((size_t)(n > 0 ? n : 1), sizeof(target_t));
    if (self->t == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    self->n = n;
    for (Py_ssize_t i = 0; i < n; i++) {
        target_t *t = &self->t[i];
        PyObject *fit, *spec = PySequence_Fast_GET_ITEM(seq, i);
        t->out_lo = -INFINITY;
        t->out_hi = INFINITY;
        if (PyTuple_Check(spec) && PyTuple_GET_SIZE(spec) == 10) { /* with the label range */
            if (!PyArg_ParseTuple(spec, "nnddpddOdd", &t->ni, &t->bi, &t->half, &t->y_min,
                                  &t->adjusted, &t->weight, &t->shift_var, &fit, &t->out_lo,
                                  &t->out_hi))
                goto fail;
        } else if (!PyArg_ParseTuple(spec, "nnddpddO", &t->ni, &t->bi, &t->half, &t->y_min,
                                     &t->adjusted, &t->weight, &t->shift_var, &fit))
            goto fail;
        if (t->bi >= self->n_bases) {
            PyErr_Format(PyExc_ValueError, "Finish: target %zd reads prior value %zd of %zd", i,
                         t->bi, self->n_bases);
            goto fail;
        }
        if (fit == Py_None) continue;
        PyObject *knots, *segs;
        if (!PyArg_ParseTuple(fit, "OOd", &knots, &segs, &t->residual_var)) goto fail;
        if ((t->knots = copy_floats(knots, -1, &t->n_knots, "knots")) == NULL) goto fail;
        if (t->n_knots < 2) {
            PyErr_SetString(PyExc_ValueError, "Finish: a session fit needs at least two knots");
            goto fail;
        }
        if ((t->seg = copy_floats(segs, SEGMENT * (t->n_knots - 1), NULL, "segments")) == NULL)
            goto fail;
    }
    Py_DECREF(seq);
    Py_INCREF(result);
    self->result = result;
    if (names != Py_None) {
        Py_INCREF(names);
        self->names = names;
    }
    self->empty = PyUnicode_FromString("");
    return self->empty == NULL ? -1 : 0;
fail:
    Py_DECREF(seq);
    return -1;
}

/* The result type's (value, std, True, "") (tuple.__new__(Estimate, ...) without the call). */
static PyObject *make_result(FinishObject *self, double value, double std) {
    PyTypeObject *type = (PyTypeObject *)self->result;
    PyObject *e = type->tp_alloc(type, 4);
    if (e == NULL) return NULL;
    PyObject *v = PyFloat_FromDouble(value), *s = PyFloat_FromDouble(std);
    if (v == NULL || s == NULL) {
        Py_XDECREF(v);
        Py_XDECREF(s);
        Py_DECREF(e);
        return NULL;
    }
    PyTuple_SET_ITEM(e, 0, v);
    PyTuple_SET_ITEM(e, 1, s);
    Py_INCREF(Py_True);
    PyTuple_SET_ITEM(e, 2, Py_True);
    Py_INCREF(self->empty);
    PyTuple_SET_ITEM(e, 3, self->empty);
    return e;
}

/* finish(values, nets_out, direction): values the input tuple the priors read, nets_out a
 * tuple of floats (or None when no target reads one), direction a number (the session fit's;
 * any object when no target has a fit). */
static PyObject *finish_call(FinishObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "finish(values, nets_out, direction)");
        return NULL;
    }
    PyObject *values = args[0], *nets = args[1];
    if (!PyTuple_Check(values) || (nets != Py_None && !PyTuple_Check(nets))) {
        PyErr_SetString(PyExc_TypeError, "finish: values and nets_out must be tuples");
        return NULL;
    }
    double *bases = self->bases;
    for (Py_ssize_t g = 0, off = 0; g < self->n_priors; g++) {
        if (prior_values(&self->priors[g], &PyTuple_GET_ITEM(values, 0),
                         PyTuple_GET_SIZE(values), bases + off) < 0)
            return NULL;
        off += self->priors[g].spread ? 4 : 1;
    }
    double d = 0.0;
    int have_d = 0;
    PyObject *out = self->names ? PyDict_New() : NULL;
    if (self->names && out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < self->n; i++) {
        const target_t *t = &self->t[i];
        double value = 0.0, std = 0.0;
        if (t->ni >= 0) {
            if (nets == Py_None || t->ni + 1 >= PyTuple_GET_SIZE(nets)) {
                PyErr_SetString(PyExc_IndexError, "finish: nets_out is too short");
                goto fail;
            }
            double o = PyFloat_AsDouble(PyTuple_GET_ITEM(nets, t->ni));
            double var = PyFloat_AsDouble(PyTuple_GET_ITEM(nets, t->ni + 1));
            if (PyErr_Occurred()) goto fail;
            value = (o + 1.0) * t->half + t->y_min;
            std = sqrt(var) * t->half;
        }
        if (t->adjusted) {
            const double base = t->bi >= 0 ? bases[t->bi] : 0.0;
            value = base + t->weight * value;
            if (t->weight != 1.0) std = t->weight * std;
            std = sqrt(std * std + t->shift_var);
            if (t->n_knots) {
                if (!have_d) {  /* as ScalarFit: a non-number raises, a non-finite one is 0 */
                    d = PyFloat_AsDouble(args[2]);
                    if (d == -1.0 && PyErr_Occurred()) goto fail;
                    if (!isfinite(d)) d = 0.0;
                    have_d = 1;
                }
                const double lo = t->knots[0], hi = t->knots[t->n_knots - 1];
                double x = value > lo ? value : lo;  /* NaN: the first knot, as np.clip's */
                if (x > hi) x = hi;
                Py_ssize_t a_i = 0, b_i = t->n_knots; /* bisect_right */
                while (a_i < b_i) {
                    Py_ssize_t mid = (a_i + b_i) / 2;
                    if (x < t->knots[mid]) b_i = mid;
                    else a_i = mid + 1;
                }
                Py_ssize_t k = a_i - 1, n2 = t->n_knots - 2;
                if (k < 0) k = 0;
                if (k > n2) k = n2;
                const double *s = t->seg + SEGMENT * k;
                const double tt = (x - s[0]) * s[1], a = 1.0 - tt;
                const double loop = a * (a * s[9] + tt * s[10]) + tt * tt * s[11];
                const double cross = a * (a * s[12] + tt * s[13]) + tt * tt * s[14];
                const double quad =
                    a * (a * s[6] + tt * s[7]) + tt * tt * s[8] + d * (d * loop + cross);
                const double var = quad + t->residual_var + std * std;
                value = value + (a * s[2] + tt * s[3] + d * (a * s[4] + tt * s[5]));
                std = sqrt(var);
            }
        }
        if (!(value >= t->out_lo && value <= t->out_hi)) { /* NaN too: the general path */
            PyErr_SetString(PyExc_ValueError, "finish: an estimate outside its label range");
            goto fail;
        }
        PyObject *e = make_result(self, value, std);
        if (e == NULL) goto fail;
        if (out == NULL) return e; /* one target */
        int err = PyDict_SetItem(out, PyTuple_GET_ITEM(self->names, i), e);
        Py_DECREF(e);
        if (err < 0) goto fail;
    }
    return out;
fail:
    Py_XDECREF(out);
    return NULL;
}

static PyMethodDef finish_methods[] = {
    {"finish", (PyCFunction)(void (*)(void))finish_call, METH_FASTCALL,
     "finish(values, nets_out, direction) -> {name: Estimate} (or the one Estimate)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject FinishType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig.estimator._native.Finish",
    .tp_basicsize = sizeof(FinishObject),
    .tp_dealloc = (destructor)finish_free,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Finish(names, result_type, priors, specs): the fast path's priors and last step",
    .tp_methods = finish_methods,
    .tp_init = (initproc)finish_init,
    .tp_new = PyType_GenericNew,
};

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT, "_native", "The live estimator's network pass and last step in C.", -1, NULL,
};

PyMODINIT_FUNC PyInit__native(void) {
    if (PyType_Ready(&NetworksType) < 0 || PyType_Ready(&FinishType) < 0) return NULL;
    PyObject *m = PyModule_Create(&native_module);
    if (m == NULL) return NULL;
    Py_INCREF(&NetworksType);
    if (PyModule_AddObject(m, "Networks", (PyObject *)&NetworksType) < 0) {
        Py_DECREF(&NetworksType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&FinishType);
    if (PyModule_AddObject(m, "Finish", (PyObject *)&FinishType) < 0) {
        Py_DECREF(&FinishType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
