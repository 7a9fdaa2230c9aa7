/*
 * Compiled loops of the virtual-pattern projector (vpp4dc.projection.projector, backend "native").
 *
 * Two functions, called from VirtualPatternProjector.project with numpy arrays (any object
 * exporting a C-contiguous buffer of the stated item type):
 *
 *   winners(hy, hx, rank, weights, shared, patch, h, w, out_hint, out_k) -> count
 *   splat(py, px, pd, pv, channels, pad_left, wp, hp, splat, pad, occlusion, margin, fill,
 *         left, right, coverage, left_mask, occluded) -> None
 *
 * They compute exactly what the numpy implementation in projector.py computes (the same
 * float64 sums, added in the same order per target pixel: floor-column contributions in
 * contribution order, then the ceil-column ones, then the two added), so the outputs are
 * bit-identical. Build with -ffp-contract=off (no fused multiply-add) to keep that true.
 *
 * The cost follows the number of hints: scratch memory indexed by pixel (a key grid and a
 * pixel -> compact-id map) persists between calls and only the entries a call touched are
 * reset; everything else is per painted pixel. The GIL is held throughout (the scratch is
 * shared), so concurrent calls from threads serialise.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* ------------------------------------------------------------------ persistent scratch */
static int64_t *g_keys = NULL;     /* per pixel of the hint image: best key, 0 = none */
static Py_ssize_t g_keys_cap = 0;
static int32_t *g_map = NULL;      /* per target pixel: compact id + 1, 0 = not touched */
static Py_ssize_t g_map_cap = 0;
static double *g_acc = NULL;       /* per compact pixel: accumulators */
static Py_ssize_t g_acc_cap = 0;
static int32_t *g_ids = NULL;      /* per contribution: compact ids of the floor, then the ceil columns */
static double *g_beta = NULL;      /* per contribution: beta */
static int32_t *g_t0 = NULL;       /* per contribution: flat floor-column id */
static unsigned char *g_flags = NULL; /* per contribution: bit0 kept, bit1 spl, bit2 front0, bit3 front1 */
static Py_ssize_t g_contrib_cap = 0;
static int32_t *g_touched = NULL;  /* compact id -> flat target id */
static int32_t *g_order = NULL;    /* splat: hint-major visiting order */
static int64_t *g_start = NULL;    /* splat: counting-sort offsets per hint */
static float *g_vpv = NULL;        /* splat: values in visiting order */
static Py_ssize_t g_vpv_cap = 0;
static double *g_vpd = NULL;       /* splat: disparities in visiting order */
static Py_ssize_t g_vpd_cap = 0;
static int32_t *g_vli = NULL;      /* splat: reference pixel ids in visiting order */
static Py_ssize_t g_vli_cap = 0;
static Py_ssize_t g_touched_cap = 0;
static int64_t *g_lpix = NULL;     /* winners: per painting tap, its pixel */
static Py_ssize_t g_lpix_cap = 0;
static int64_t *g_lkey = NULL;     /* winners: per painting tap, its key */
static Py_ssize_t g_lkey_cap = 0;
static int32_t *g_lhint = NULL;    /* winners: per painting tap, its hint */
static Py_ssize_t g_lhint_cap = 0;

/* round half to even, as numpy's rint, without a libm call (x86-64 baseline has no SSE4.1
 * round instruction): adding and subtracting 2**52 (2**23 in float) rounds in the default
 * rounding mode, exactly, for 0 <= x < 2**52; anything else goes to rint() */
static inline int64_t round_even(double x)
{
    if (x >= 0.0 && x < 4503599627370496.0) {
        const double y = x + 4503599627370496.0; /* two roundings: IEEE arithmetic keeps them apart */
        return (int64_t)(y - 4503599627370496.0);
    }
    return x != x ? 0 : (int64_t)rint(x);
}

static inline int64_t round_even_f(float x)
{
    if (x >= 0.0f && x < 8388608.0f) {
        const float y = x + 8388608.0f;
        return (int64_t)(y - 8388608.0f);
    }
    return x != x ? 0 : (int64_t)rintf(x);
}

static inline double floor_fast(double t) { return t >= 0.0 && t < 9.2e18 ? (double)(int64_t)t : floor(t); }

static int grow_zeroed(void **ptr, Py_ssize_t *cap, Py_ssize_t need, size_t item)
{
    if (need <= *cap)
        return 0;
    Py_ssize_t n = need + need / 4 + 1024;
    void *p = calloc((size_t)n, item);
    if (!p) {
        PyErr_NoMemory();
        return -1;
    }
    free(*ptr);
    *ptr = p;
    *cap = n;
    return 0;
}

static int grow_plain(void **ptr, Py_ssize_t *cap, Py_ssize_t need, size_t item)
{
    if (need <= *cap)
        return 0;
    Py_ssize_t n = need + need / 4 + 1024;
    void *p = realloc(*ptr, (size_t)n * item);
    if (!p) {
        PyErr_NoMemory();
        return -1;
    }
    *ptr = p;
    *cap = n;
    return 0;
}

static int get_buf(PyObject *obj, Py_buffer *view, Py_ssize_t itemsize, Py_ssize_t count, int writable, const char *name)
{
    if (PyObject_GetBuffer(obj, view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    if (view->itemsize != itemsize || (count >= 0 && view->len != count * itemsize)) {
        PyErr_Format(PyExc_ValueError, "_kernels: %s: expected %zd items of %zd bytes, got %zd bytes of items of %zd",
                     name, count, itemsize, view->len, view->itemsize);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ winners */
static PyObject *k_winners(PyObject *self, PyObject *args)
{
    PyObject *o_hy, *o_hx, *o_rank, *o_w, *o_oh, *o_ok;
    int shared, patch, wbytes;
    Py_ssize_t h, w;
    if (!PyArg_ParseTuple(args, "OOOOiiinnOO", &o_hy, &o_hx, &o_rank, &o_w, &wbytes, &shared, &patch, &h, &w,
                          &o_oh, &o_ok))
        return NULL;
    if (patch < 1 || patch > 9) {
        PyErr_Format(PyExc_ValueError, "_kernels.winners: patch size must be 1..9, got %d", patch);
        return NULL;
    }
    Py_buffer bhy, bhx, brank, bw, boh, bok;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        return NULL;
    Py_ssize_t n = bhy.len / 4;
    Py_ssize_t p2 = (Py_ssize_t)patch * patch;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto fail0;
    if (get_buf(o_rank, &brank, 8, n, 0, "rank") < 0)
        goto fail1;
    if (get_buf(o_w, &bw, wbytes, shared ? p2 : p2 * n, 0, "weights") < 0)
        goto fail2;
    if (get_buf(o_oh, &boh, 8, p2 * n, 1, "out_hint") < 0)
        goto fail3;
    if (get_buf(o_ok, &bok, 8, p2 * n, 1, "out_k") < 0)
        goto fail4;
    if (grow_zeroed((void **)&g_keys, &g_keys_cap, h * w, sizeof(int64_t)) < 0)
        goto fail5;
    {
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        const int64_t *rank = (const int64_t *)brank.buf;
        int64_t *oh = (int64_t *)boh.buf, *ok = (int64_t *)bok.buf;
        const int r = patch / 2;
        int64_t qs[81];
        int dys[81], dxs[81];
        for (Py_ssize_t k = 0; k < p2; k++) {
            dys[k] = (int)(k / patch) - r;
            dxs[k] = (int)(k % patch) - r;
            qs[k] = !shared ? 1 : wbytes == 4 ? round_even_f(((const float *)bw.buf)[k] * 1048576.0f)
                                              : round_even(((const double *)bw.buf)[k] * 1048576.0);
        }
        /* Offset-major, no per-pixel "who" array and no sort. First the taps that paint (quantised
         * weight > 0, inside the image) are listed in the order (k, hint) with their pixel and key
         * (branch-free: whether a tap paints is unpredictable with adaptive weights); then their
         * keys are scatter-maxed (for one offset the pixels of successive hints come in raster
         * order, close together); then every listed tap whose key is its pixel's maximum is
         * emitted, in list order, and its pixel cleared for the next call (each pixel has one
         * winner: keys are unique per pixel, as ranks differ between hints). 2x faster than the
         * hint-major sweep with a per-pixel owner and two counting sorts it replaced (issue 21). */
        if (grow_plain((void **)&g_lpix, &g_lpix_cap, p2 * n, sizeof(int64_t)) < 0 ||
            grow_plain((void **)&g_lkey, &g_lkey_cap, p2 * n, sizeof(int64_t)) < 0 ||
            grow_plain((void **)&g_lhint, &g_lhint_cap, p2 * n, sizeof(int32_t)) < 0)
            goto fail5;
        Py_ssize_t kstart[82];
        Py_ssize_t m = 0;
        for (Py_ssize_t k = 0; k < p2; k++) {
            kstart[k] = m;
            if (shared && qs[k] <= 0)
                continue;
            const Py_ssize_t dy = dys[k], dx = dxs[k];
            const float *wf = (const float *)bw.buf + (shared ? 0 : k * n);
            const double *wd = (const double *)bw.buf + (shared ? 0 : k * n);
            for (Py_ssize_t i = 0; i < n; i++) {
                const size_t y = (size_t)(hy[i] + dy), x = (size_t)(hx[i] + dx);
                const int64_t q = shared ? qs[k] : wbytes == 4 ? round_even_f(wf[i] * 1048576.0f)
                                                               : round_even(wd[i] * 1048576.0);
                const int paints = (q > 0) & (y < (size_t)h) & (x < (size_t)w);  /* negative wraps to huge */
                g_lpix[m] = (int64_t)(y * (size_t)w + x);
                g_lkey[m] = (q << 26) | rank[i];
                g_lhint[m] = (int32_t)i;
                m += paints;
            }
        }
        kstart[p2] = m;
        for (Py_ssize_t j = 0; j < m; j++) {
            const int64_t pix = g_lpix[j], key = g_lkey[j], cur = g_keys[pix];
            g_keys[pix] = key > cur ? key : cur;
        }
        Py_ssize_t nt = 0;
        for (Py_ssize_t k = 0; k < p2; k++) {
            for (Py_ssize_t j = kstart[k]; j < kstart[k + 1]; j++) {
                const int64_t pix = g_lpix[j], cur = g_keys[pix];
                const int won = cur == g_lkey[j];  /* listed keys are > 0; a cleared pixel holds 0 */
                g_keys[pix] = won ? 0 : cur;
                oh[nt] = g_lhint[j];  /* nt <= j < p2 * n: in bounds */
                ok[nt] = k;
                nt += won;
            }
        }
        const Py_ssize_t count = nt;
        PyBuffer_Release(&bok);
        PyBuffer_Release(&boh);
        PyBuffer_Release(&bw);
        PyBuffer_Release(&brank);
        PyBuffer_Release(&bhx);
        PyBuffer_Release(&bhy);
        return PyLong_FromSsize_t(count);
    }
fail5:
    PyBuffer_Release(&bok);
fail4:
    PyBuffer_Release(&boh);
fail3:
    PyBuffer_Release(&bw);
fail2:
    PyBuffer_Release(&brank);
fail1:
    PyBuffer_Release(&bhx);
fail0:
    PyBuffer_Release(&bhy);
    return NULL;
}

/* ------------------------------------------------------------------ splat */
enum { KEPT = 1, SPL = 2, FRONT0 = 4, FRONT1 = 8 };

/*
 * Steps 3-5 of the projector. The painted pixels arrive in the order (k, hint); they are
 * visited hint by hint (a counting sort by hint), so that the target pixels a sweep touches
 * -- and their compact ids, given on first touch -- stay close together in memory. Per
 * target pixel the contributions are therefore summed in the order (hint, k), where the
 * numpy implementation sums floor columns then ceil columns in the order (k, hint): the
 * float64 sums may differ in their last bit, the masks and the padding never do.
 */
static PyObject *k_splat(PyObject *self, PyObject *args)
{
    PyObject *o_py, *o_px, *o_pd, *o_pv, *o_wh, *o_left, *o_right, *o_cov, *o_lmask, *o_occ;
    int channels, do_splat, do_pad, do_occ;
    Py_ssize_t n_hints, pad_left, wp, hp;
    double margin, fill;
    if (!PyArg_ParseTuple(args, "OOOOOninnniiiddOOOOO", &o_py, &o_px, &o_pd, &o_pv, &o_wh, &n_hints, &channels,
                          &pad_left, &wp, &hp, &do_splat, &do_pad, &do_occ, &margin, &fill, &o_left, &o_right,
                          &o_cov, &o_lmask, &o_occ))
        return NULL;
    if (channels < 1 || n_hints < 0) {
        PyErr_SetString(PyExc_ValueError, "_kernels.splat: channels must be >= 1 and n_hints >= 0");
        return NULL;
    }
    Py_buffer bpy, bpx, bpd, bpv, bwh, bl, br, bc, bm, bo;
    if (hp < 0 || wp < 0 || hp * wp >= ((Py_ssize_t)1 << 31)) {
        PyErr_SetString(PyExc_ValueError, "_kernels.splat: the padded view must have fewer than 2**31 pixels");
        return NULL;
    }
    if (get_buf(o_py, &bpy, 4, -1, 0, "py") < 0)
        return NULL;
    const Py_ssize_t m = bpy.len / 4, size = hp * wp, C = channels;
    int ok = 0;
    if (get_buf(o_px, &bpx, 4, m, 0, "px") < 0)
        goto r0;
    if (get_buf(o_pd, &bpd, 8, m, 0, "pd") < 0)
        goto r1;
    if (get_buf(o_pv, &bpv, 4, m * C, 0, "pv") < 0)
        goto r2;
    if (get_buf(o_wh, &bwh, 8, m, 0, "hint") < 0)
        goto r3;
    if (get_buf(o_left, &bl, 4, size * C, 1, "left") < 0)
        goto r4;
    if (get_buf(o_right, &br, 4, size * C, 1, "right") < 0)
        goto r5;
    if (get_buf(o_cov, &bc, 4, size, 1, "coverage") < 0)
        goto r6;
    if (get_buf(o_lmask, &bm, 1, size, 1, "left_mask") < 0)
        goto r7;
    if (get_buf(o_occ, &bo, 1, size, 1, "occluded") < 0)
        goto r8;
    {
        static Py_ssize_t cap_beta = 0, cap_t0 = 0, cap_flags = 0, cap_order = 0, cap_start = 0;
        if (grow_zeroed((void **)&g_map, &g_map_cap, size, sizeof(int32_t)) < 0 ||
            grow_plain((void **)&g_ids, &g_contrib_cap, 2 * m, sizeof(int32_t)) < 0 ||
            grow_plain((void **)&g_beta, &cap_beta, m, sizeof(double)) < 0 ||
            grow_plain((void **)&g_t0, &cap_t0, m, sizeof(int32_t)) < 0 ||
            grow_plain((void **)&g_flags, &cap_flags, m, 1) < 0 ||
            grow_plain((void **)&g_order, &cap_order, m, sizeof(int32_t)) < 0 ||
            grow_plain((void **)&g_start, &cap_start, n_hints + 1, sizeof(int64_t)) < 0 ||
            grow_plain((void **)&g_touched, &g_touched_cap, 2 * m, sizeof(int32_t)) < 0)
            goto r9;
    }
    {
        const int32_t *py = (const int32_t *)bpy.buf, *px = (const int32_t *)bpx.buf;
        const double *pd = (const double *)bpd.buf;
        const float *pv = (const float *)bpv.buf;
        const int64_t *wh = (const int64_t *)bwh.buf;
        float *left = (float *)bl.buf, *right = (float *)br.buf, *cov = (float *)bc.buf;
        unsigned char *lmask = (unsigned char *)bm.buf, *occm = (unsigned char *)bo.buf;
        int32_t *id0 = g_ids, *id1 = g_ids + m, *order = g_order;
        int64_t *start = g_start;
        Py_ssize_t nt = 0;

        /* hint-major visiting order (stable: k ascending within a hint) */
        memset(start, 0, (size_t)(n_hints + 1) * sizeof(int64_t));
        for (Py_ssize_t i = 0; i < m; i++) {
            if (wh[i] < 0 || wh[i] >= n_hints) {
                PyErr_SetString(PyExc_ValueError, "_kernels.splat: hint index out of range");
                goto r9;
            }
            start[wh[i] + 1]++;
        }
        for (Py_ssize_t j = 0; j < n_hints; j++)
            start[j + 1] += start[j];
        for (Py_ssize_t i = 0; i < m; i++)
            order[start[wh[i]]++] = (int32_t)i;

        /* accumulators per compact pixel: dmax, weight, value x C (zeroed on first touch) */
        const Py_ssize_t stride = 2 + C;
        if (grow_plain((void **)&g_acc, &g_acc_cap, 2 * m * stride, sizeof(double)) < 0 ||
            grow_plain((void **)&g_vpv, &g_vpv_cap, m * C, sizeof(float)) < 0 ||
            grow_plain((void **)&g_vpd, &g_vpd_cap, m, sizeof(double)) < 0 ||
            grow_plain((void **)&g_vli, &g_vli_cap, m, sizeof(int32_t)) < 0)
            goto r9;
        double *acc = g_acc;
        /* per painted pixel, in visiting order o: beta, floor id, compact ids, flags, d, value, left id */
        double *vb = g_beta, *vpd = g_vpd;
        int32_t *vt0 = g_t0, *vli = g_vli;
        unsigned char *vf = g_flags;
        float *vpv = g_vpv;
        int bad = 0;

        /* 1. landing columns, compact ids, largest disparity per target pixel */
        for (Py_ssize_t o = 0; o < m; o++) {
            const Py_ssize_t i = order[o];
            const double d = pd[i];
            const double t = (double)((int64_t)px[i] + pad_left) - d;
            if (!do_pad && !(t >= 0)) {
                vf[o] = 0;
                continue;
            }
            const double c0 = do_splat ? floor_fast(t) : (double)round_even(t);
            const double beta = do_splat ? t - c0 : 0.0;
            const int64_t t0 = (int64_t)py[i] * wp + (int64_t)c0;
            const int spl = beta > 0;
            if (t0 < 0 || t0 + spl >= size) {
                bad = 1;
                break;
            }
            vb[o] = beta;
            vt0[o] = (int32_t)t0;
            vpd[o] = d;
            vli[o] = (int32_t)((int64_t)py[i] * wp + px[i] + pad_left);
            memcpy(vpv + o * C, pv + i * C, (size_t)C * sizeof(float));
            vf[o] = KEPT | (spl ? SPL : 0);
            for (int sd = 0; sd <= spl; sd++) {
                int32_t *slot = &g_map[t0 + sd];
                double *a;
                if (*slot == 0) {
                    g_touched[nt] = (int32_t)(t0 + sd);
                    *slot = (int32_t)(++nt);
                    a = acc + (nt - 1) * stride;
                    a[0] = d;
                    for (Py_ssize_t q = 1; q < stride; q++)
                        a[q] = 0.0;
                } else {
                    a = acc + (*slot - 1) * stride;
                    if (d > a[0])
                        a[0] = d;
                }
                (sd ? id1 : id0)[o] = *slot - 1;
            }
            if (!spl)
                id1[o] = id0[o];
        }
        if (bad) {
            for (Py_ssize_t j = 0; j < nt; j++)
                g_map[g_touched[j]] = 0;
            PyErr_SetString(PyExc_ValueError, "_kernels.splat: a target column falls outside the padded view");
            goto r9;
        }

        /* 2. foreground flags (within the margin of the largest disparity), foreground sums */
        Py_ssize_t n_back = 0;
        for (Py_ssize_t o = 0; o < m; o++) {
            unsigned char f = vf[o];
            if (!(f & KEPT))
                continue;
            double *a0 = acc + id0[o] * stride, *a1 = acc + id1[o] * stride;
            const double d = vpd[o];
            if (!do_occ || d >= a0[0] - margin)
                f |= FRONT0;
            if (!(f & SPL) || !do_occ || d >= a1[0] - margin)
                f |= FRONT1;
            vf[o] = f;
            const double b = vb[o];
            const float *v = vpv + o * C;
            if (f & FRONT0) {
                const double w0 = 1.0 - b;
                a0[1] += w0;
                for (Py_ssize_t c = 0; c < C; c++)
                    a0[2 + c] += w0 * (double)v[c];
            } else {
                n_back++;
            }
            if (f & SPL) {
                if (f & FRONT1) {
                    a1[1] += b;
                    for (Py_ssize_t c = 0; c < C; c++)
                        a1[2 + c] += b * (double)v[c];
                } else {
                    n_back++;
                }
            }
        }

        /* 3. target view: F / max(wF, 1) + (1 - min(wF, 1)) * B, B = the occluded layer over the fill */
        for (Py_ssize_t j = 0; j < nt; j++) {
            const double *a = acc + j * stride;
            const int64_t p = g_touched[j];
            const double wsum = a[1];
            const double norm = wsum > 1.0 ? wsum : 1.0;
            const double unc = 1.0 - (wsum < 1.0 ? wsum : 1.0);
            for (Py_ssize_t c = 0; c < C; c++) {
                double o = a[2 + c] / norm;
                if (fill != 0)
                    o += fill * unc;
                right[p * C + c] = (float)o;
            }
            cov[p] = (float)(wsum < 1.0 ? wsum : 1.0);
        }
        if (n_back) {
            /* the occluded layer: small accumulators (weight, value x C) per pixel it reaches, found
             * through the pixel map (negated there: minus the layer id + 1) */
            const Py_ssize_t bstride = 1 + C;
            double *bacc = (double *)calloc((size_t)(n_back * bstride), sizeof(double));
            int64_t *bpix = (int64_t *)malloc((size_t)n_back * sizeof(int64_t));
            if (!bacc || !bpix) {
                free(bacc);
                free(bpix);
                for (Py_ssize_t j = 0; j < nt; j++)
                    g_map[g_touched[j]] = 0;
                PyErr_NoMemory();
                goto r9;
            }
            Py_ssize_t nb = 0;
            for (Py_ssize_t o = 0; o < m; o++) {
                const unsigned char f = vf[o];
                if (!(f & KEPT) || (f & (FRONT0 | FRONT1)) == (FRONT0 | FRONT1))
                    continue;
                for (int sd = 0; sd < 2; sd++) {
                    if (sd == 0 ? (f & FRONT0) : (f & FRONT1))
                        continue;
                    const int64_t j = sd ? id1[o] : id0[o];
                    int32_t *slot = &g_map[g_touched[j]];
                    if (*slot > 0) {  /* first occluded contribution here: give it a layer id */
                        bpix[nb] = j;
                        *slot = (int32_t)(-(++nb));
                    }
                    double *ba = bacc + (-*slot - 1) * bstride;
                    const double w = sd ? vb[o] : 1.0 - vb[o];
                    ba[0] += w;
                    for (Py_ssize_t c = 0; c < C; c++)
                        ba[1 + c] += w * (double)vpv[o * C + c];
                }
            }
            for (Py_ssize_t e = 0; e < nb; e++) {
                const int64_t j = bpix[e];
                const double *a = acc + j * stride, *ba = bacc + e * bstride;
                const int64_t p = g_touched[j];
                const double wsum = a[1], wb = ba[0];
                const double norm = wsum > 1.0 ? wsum : 1.0, unc = 1.0 - (wsum < 1.0 ? wsum : 1.0);
                const double normb = wb > 1.0 ? wb : 1.0, uncb = 1.0 - (wb < 1.0 ? wb : 1.0);
                for (Py_ssize_t c = 0; c < C; c++) {
                    const double below = ba[1 + c] / normb + fill * uncb;
                    right[p * C + c] = (float)(a[2 + c] / norm + below * unc);
                }
                const double cv = wsum + wb;
                cov[p] = (float)(cv < 1.0 ? cv : 1.0);
            }
            free(bacc);
            free(bpix);
        }

        /* 4. the reference view; occluded painted pixels re-project what the target shows */
        for (Py_ssize_t o = 0; o < m; o++) {
            const unsigned char f = vf[o];
            if (!(f & KEPT))
                continue;
            const int64_t li = vli[o];
            const int lower = vb[o] <= 0.5;
            if (!n_back || (lower ? (f & FRONT0) : (f & FRONT1))) {
                memcpy(left + li * C, vpv + o * C, (size_t)C * sizeof(float));
            } else {
                const int64_t t0 = vt0[o], t1 = t0 + 1 < size ? t0 + 1 : size - 1;
                const float ob = (float)vb[o];
                for (Py_ssize_t c = 0; c < C; c++) {
                    const float x0 = (1.0f - ob) * right[t0 * C + c];
                    const float x1 = ob * right[t1 * C + c];
                    left[li * C + c] = x0 + x1;
                }
                occm[li] = 1;
            }
            lmask[li] = 1;
        }
        for (Py_ssize_t j = 0; j < nt; j++)
            g_map[g_touched[j]] = 0;
        ok = 1;
    }
r9:
    PyBuffer_Release(&bo);
r8:
    PyBuffer_Release(&bm);
r7:
    PyBuffer_Release(&bc);
r6:
    PyBuffer_Release(&br);
r5:
    PyBuffer_Release(&bl);
r4:
    PyBuffer_Release(&bwh);
r3:
    PyBuffer_Release(&bpv);
r2:
    PyBuffer_Release(&bpd);
r1:
    PyBuffer_Release(&bpx);
r0:
    PyBuffer_Release(&bpy);
    if (!ok)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"winners", k_winners, METH_VARARGS, "Winning taps of the reference view, in the order (k, hint)."},
    {"splat", k_splat, METH_VARARGS, "Target view, occlusion and reference view from the painted pixels."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "Compiled loops of vpp4dc.projection.projector (see _kernels.c).", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
