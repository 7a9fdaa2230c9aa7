/*
 * Exact nearest-valid-pixel transform (vpp4dc.completion.baselines.nearest_interpolation).
 *
 *   nearest(valid, out) -> None
 *
 * valid: C-contiguous uint8 (H, W), nonzero = valid pixel (at least one); out: C-contiguous
 * int64 (H, W), written with the row-major flat index r * W + c of the valid pixel nearest to
 * each pixel in exact squared Euclidean distance; ties go to the valid pixel first in row-major
 * order (smallest r, then smallest c), as the numpy implementation in baselines.py decides.
 *
 * Two O(H W) passes (Meijster / Felzenszwalb-Huttenlocher): per column the nearest valid row
 * (the upper one on ties), then per row the lower envelope of the parabolas
 * (x - c)^2 + (y - r_c)^2 in exact integer arithmetic (intersections kept as fractions, a
 * parabola that only touches the envelope at one point is kept, so every tie is seen).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>

static int get_buffer(PyObject *obj, Py_buffer *view, Py_ssize_t itemsize, Py_ssize_t n, int writable,
                      const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0)) < 0) return -1;
    if (view->itemsize != itemsize || view->len != n * itemsize) {
        PyErr_Format(PyExc_ValueError, "nearest: %s has the wrong item size or length", name);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* Column pass: rows[y * w + x] = the valid row nearest to y in column x (upper on ties), -1 if none. */
static void column_pass(const uint8_t *valid, Py_ssize_t h, Py_ssize_t w, int32_t *rows, int32_t *last) {
    for (Py_ssize_t x = 0; x < w; x++) last[x] = -1;
    for (Py_ssize_t y = 0; y < h; y++) {
        const uint8_t *v = valid + y * w;
        int32_t *r = rows + y * w;
        for (Py_ssize_t x = 0; x < w; x++) {
            if (v[x]) last[x] = (int32_t)y;
            r[x] = last[x];
        }
    }
    for (Py_ssize_t x = 0; x < w; x++) last[x] = -1;
    for (Py_ssize_t y = h - 1; y >= 0; y--) {
        const uint8_t *v = valid + y * w;
        int32_t *r = rows + y * w;
        for (Py_ssize_t x = 0; x < w; x++) {
            if (v[x]) last[x] = (int32_t)y;
            if (last[x] >= 0 && (r[x] < 0 || last[x] - y < y - r[x])) r[x] = last[x];
        }
    }
}

/* Row pass for row y: the lower envelope of the columns' parabolas, then each pixel's winner. */
static void row_pass(Py_ssize_t y, Py_ssize_t w, const int32_t *rows, int64_t *out, int32_t *v, int64_t *znum,
                     int64_t *zden) {
    const int32_t *r = rows + y * w;
    Py_ssize_t k = -1;
    for (Py_ssize_t q = 0; q < w; q++) {
        if (r[q] < 0) continue;
        int64_t fq = (int64_t)(y - r[q]) * (y - r[q]) + (int64_t)q * q;
        int64_t num = 0, den = 1;
        while (k >= 0) {
            int64_t p = v[k];
            int64_t fp = (int64_t)(y - r[p]) * (y - r[p]) + p * p;
            num = fq - fp;
            den = 2 * (q - p);
            /* pop v[k] only if the new parabola beats it strictly before its segment starts */
            if (k > 0 && num * zden[k] < znum[k] * den) { k--; continue; }
            break;
        }
        k++;
        v[k] = (int32_t)q;
        znum[k] = num;
        zden[k] = den;  /* z[0] is -inf: never compared */
    }
    Py_ssize_t n = k + 1;
    k = 0;
    for (Py_ssize_t x = 0; x < w; x++) {
        while (k + 1 < n && znum[k + 1] <= (int64_t)x * zden[k + 1]) k++;
        int64_t best_c = v[k], best_r = r[best_c];
        int64_t best_d = (x - best_c) * (x - best_c) + (y - best_r) * (y - best_r);
        for (Py_ssize_t j = k; j >= 1 && znum[j] == (int64_t)x * zden[j]; j--) {
            int64_t c = v[j - 1], rr = r[c];
            int64_t d = (x - c) * (x - c) + (y - rr) * (y - rr);
            if (d < best_d || (d == best_d && (rr < best_r || (rr == best_r && c < best_c)))) {
                best_d = d; best_r = rr; best_c = c;
            }
        }
        out[y * w + x] = best_r * (int64_t)w + best_c;
    }
}

static PyObject *k_nearest(PyObject *self, PyObject *args) {
    PyObject *valid_obj, *out_obj;
    Py_ssize_t h, w;
    if (!PyArg_ParseTuple(args, "OOnn", &valid_obj, &out_obj, &h, &w)) return NULL;
    if (h < 1 || w < 1) { PyErr_SetString(PyExc_ValueError, "nearest: empty image"); return NULL; }
    Py_buffer vb, ob;
    if (get_buffer(valid_obj, &vb, 1, h * w, 0, "valid") < 0) return NULL;
    if (get_buffer(out_obj, &ob, 8, h * w, 1, "out") < 0) { PyBuffer_Release(&vb); return NULL; }
    int32_t *rows = malloc(sizeof(int32_t) * (size_t)(h * w));
    int32_t *scratch = malloc(sizeof(int32_t) * (size_t)(2 * w + 1));
    int64_t *znum = malloc(sizeof(int64_t) * (size_t)(w + 1));
    int64_t *zden = malloc(sizeof(int64_t) * (size_t)(w + 1));
    if (!rows || !scratch || !znum || !zden) {
        free(rows); free(scratch); free(znum); free(zden);
        PyBuffer_Release(&vb); PyBuffer_Release(&ob);
        return PyErr_NoMemory();
    }
    const uint8_t *valid = vb.buf;
    int64_t *out = ob.buf;
    Py_BEGIN_ALLOW_THREADS
    column_pass(valid, h, w, rows, scratch);
    for (Py_ssize_t y = 0; y < h; y++) row_pass(y, w, rows, out, scratch, znum, zden);
    Py_END_ALLOW_THREADS
    free(rows); free(scratch); free(znum); free(zden);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&ob);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"nearest", k_nearest, METH_VARARGS, "Flat index of the nearest valid pixel (exact L2, row-major ties)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_nearest", NULL, -1, methods};

PyMODINIT_FUNC PyInit__nearest(void) { return PyModule_Create(&module); }
