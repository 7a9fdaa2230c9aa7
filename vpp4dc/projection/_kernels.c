/*
 * Compiled loops of the virtual-pattern projector (vpp4dc.projection.projector, backend "native").
 *
 * Called with numpy arrays (any object exporting a C-contiguous buffer of the stated item
 * type). The two steps of VirtualPatternProjector.project's native backend:
 *
 *   winners(hy, hx, disparity, weights, weight_bytes, shared, patch, h, w) -> (hint, k), bytearrays of int64
 *   render(py, px, pd, pv, channels, pad_left, wp, hp, splat, pad, occlusion, margin, fill,
 *          left, right, coverage, left_mask, occluded, threads) -> None
 *
 * They compute exactly what the numpy implementation in projector.py computes: the same
 * winners in the same order, and the same float64 sums added in the same order per target
 * pixel (floor-column contributions in contribution order, then the ceil-column ones, then
 * the two added; the foreground and the occluded layer apart), so the pairs are bit-identical.
 * Build with -ffp-contract=off (no fused multiply-add) to keep that true.
 *
 * And the helpers that the patterns and the steps around them use whenever the module is
 * built (whichever backend), each giving exactly the values of the numpy code it replaces:
 *
 *   luminance(rgb, out, rounded, threads)                         pattern.luminance, rounded_grey
 *   adaptive_weights(grey, y0, hy, hx, table, patch, h, w, out, threads)   AdaptivePattern.weights, band of rows
 *   tap_pixels(image, h, w, C, hy, hx, patch, out)                 its few-hints path: the tap pixels,
 *   tap_weights(grey, hy, hx, table, patch, h, w, out)             then the lookups
 *   gather_values(draws, hint, k, n, per, channels, out, threads) -> bool   RandomPattern.values
 *   tap_positions(hy, hx, hd, whint, wk, patch, py, px, pd, threads) -> bool   painted_taps
 *   padding_extreme(px, pd, mode, shift) -> float                  pair_padding
 *
 * The cost follows the number of hints (plus one pass writing the output planes): scratch
 * memory indexed by pixel or by column persists between calls and only the entries a call
 * touched are reset. The GIL is held throughout (the scratch is shared), so concurrent calls
 * from threads serialise; render and the per-offset, per-tap and per-pixel loops may share
 * their work out to helper threads of their own (POSIX threads kept between calls, no Python
 * call in them: render's chunks of rows, each with its own scratch, and the loops' items),
 * which changes no result.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#ifdef __SSE2__
#include <emmintrin.h>
#endif
#if !defined(_WIN32) && !defined(VPP_NO_THREADS)
#include <pthread.h>
#define VPP_THREADS 1  /* helper threads (run_with_helpers) */
#endif

#if defined(__GNUC__) || defined(__clang__)
#define HOT_INLINE static inline __attribute__((always_inline))
#define PREFETCH(p) __builtin_prefetch(p, 1)
#else
#define HOT_INLINE static __forceinline
#define PREFETCH(p) ((void)0)
#endif
enum { PREFETCH_AHEAD = 16 };  /* scattered grid accesses: fetch this many entries ahead */
enum { BLANK_ROWS = 16 };      /* render, few painted pixels: rows blanked at a time, just before they are painted */
enum { MAX_THREADS = 8 };      /* at most this many threads per call */

#ifdef VPP_THREADS
/*
 * Helper threads, started once and kept between calls (waiting on a condition variable), so
 * that a call neither pays for starting threads nor waits for one that does not get a core:
 * run_with_helpers(nt, fn, args, size) runs fn(args[0]) on the calling thread and offers the
 * parts args[1 .. nt) to the helpers; a part no helper claims before fn(args[0]) returns is
 * not run at all, so fn must share its work out dynamically (render's chunks of rows), and the
 * call only waits for the helpers that did claim a part. A forked child starts without them.
 */
static pthread_mutex_t g_pool_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t g_pool_work = PTHREAD_COND_INITIALIZER, g_pool_done = PTHREAD_COND_INITIALIZER;
static Py_ssize_t g_pool_size = 0;            /* helpers started */
static unsigned long g_pool_gen = 0;          /* bumped for each call that offers parts */
static void *(*g_pool_fn)(void *) = NULL;     /* the open call's function (NULL: none open) */
static char *g_pool_args = NULL;
static size_t g_pool_argsize = 0;
static Py_ssize_t g_pool_next = 0, g_pool_parts = 0; /* the next part to claim, of parts */
static Py_ssize_t g_pool_active = 0;          /* helpers running a part */
static int g_pool_atfork = 0;

static void pool_after_fork(void)
{
    pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
    pthread_cond_t work = PTHREAD_COND_INITIALIZER, done = PTHREAD_COND_INITIALIZER;
    g_pool_lock = lock;
    g_pool_work = work;
    g_pool_done = done;
    g_pool_size = 0;
    g_pool_fn = NULL;
    g_pool_next = g_pool_parts = g_pool_active = 0;
}

static void *pool_helper(void *unused)
{
    (void)unused;
    unsigned long seen = 0;
    pthread_mutex_lock(&g_pool_lock);
    for (;;) {
        while (g_pool_gen == seen)
            pthread_cond_wait(&g_pool_work, &g_pool_lock);
        seen = g_pool_gen;
        if (!g_pool_fn || g_pool_next >= g_pool_parts)
            continue;
        void *(*fn)(void *) = g_pool_fn;
        void *arg = g_pool_args + (size_t)g_pool_next++ * g_pool_argsize;
        g_pool_active++;
        pthread_mutex_unlock(&g_pool_lock);
        fn(arg);
        pthread_mutex_lock(&g_pool_lock);
        if (--g_pool_active == 0)
            pthread_cond_signal(&g_pool_done);
    }
    return NULL;
}

static void run_with_helpers(Py_ssize_t nt, void *(*fn)(void *), void *args, size_t size)
{
    if (nt > MAX_THREADS)
        nt = MAX_THREADS;
    if (nt > 1) {
        pthread_mutex_lock(&g_pool_lock);
        if (!g_pool_atfork)
            g_pool_atfork = pthread_atfork(NULL, NULL, pool_after_fork) == 0;
        while (g_pool_size < nt - 1) {  /* (fewer helpers when the system has no more threads) */
            pthread_t tid;
            pthread_attr_t attr;
            pthread_attr_init(&attr);
            pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
            const int failed = pthread_create(&tid, &attr, pool_helper, NULL);
            pthread_attr_destroy(&attr);
            if (failed)
                break;
            g_pool_size++;
        }
        g_pool_fn = fn;
        g_pool_args = (char *)args;
        g_pool_argsize = size;
        g_pool_next = 1;
        g_pool_parts = nt;
        g_pool_gen++;
        pthread_cond_broadcast(&g_pool_work);
        pthread_mutex_unlock(&g_pool_lock);
    }
    fn(args);
    if (nt > 1) {
        pthread_mutex_lock(&g_pool_lock);
        g_pool_fn = NULL;  /* closed: a helper waking now claims nothing */
        while (g_pool_active > 0)
            pthread_cond_wait(&g_pool_done, &g_pool_lock);
        pthread_mutex_unlock(&g_pool_lock);
    }
}
#define CLAIM(counter) __atomic_fetch_add(counter, 1, __ATOMIC_RELAXED)
#define SET_FLAG(flag) __atomic_store_n(flag, 1, __ATOMIC_RELAXED)
#else
static void run_with_helpers(Py_ssize_t nt, void *(*fn)(void *), void *args, size_t size)
{
    (void)nt;
    (void)size;
    fn(args);
}
#define CLAIM(counter) ((*(counter))++)
#define SET_FLAG(flag) (*(flag) = 1)
#endif

/* items [0, n) of a loop, claimed in turn by the calling thread and up to nt - 1 helpers */
struct items_job {
    void (*fn)(void *ctx, Py_ssize_t item);
    void *ctx;
    Py_ssize_t n, next;
};

static void *items_worker(void *arg)
{
    struct items_job *job = *(struct items_job **)arg;
    for (;;) {
        const Py_ssize_t item = CLAIM(&job->next);
        if (item >= job->n)
            break;
        job->fn(job->ctx, item);
    }
    return NULL;
}

static void parallel_items(Py_ssize_t nt, Py_ssize_t n, void (*fn)(void *, Py_ssize_t), void *ctx)
{
    struct items_job job = {fn, ctx, n, 0};
    struct items_job *parts[MAX_THREADS];
    nt = nt < MAX_THREADS ? nt : MAX_THREADS;
    nt = nt < n ? nt : (n > 0 ? n : 1);
    for (Py_ssize_t t = 0; t < nt; t++)
        parts[t] = &job;
    run_with_helpers(nt < 1 ? 1 : nt, items_worker, parts, sizeof(parts[0]));
}
enum { ITEM = 16384 };  /* the entries of one item of the per-tap and per-pixel loops */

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

/* grow a persistent scratch array to at least `need` items (contents not kept) */
static int grow(void **ptr, Py_ssize_t *cap, Py_ssize_t need, size_t item)
{
    if (need <= *cap)
        return 0;
    Py_ssize_t n = need + need / 4 + 1024;
    void *p = malloc((size_t)n * item);
    if (!p) {
        PyErr_NoMemory();
        return -1;
    }
    free(*ptr);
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
typedef struct {
    uint64_t hi, lo;
} wkey_t;

static wkey_t *g_best = NULL;   /* per pixel of the hint image: best key so far, 0 = none */
static Py_ssize_t g_best_cap = 0;
/* per painting tap, in the order (k, hint): its pixel, hint and quantised weight */
static int32_t *g_lpix = NULL, *g_lhint = NULL, *g_lq = NULL;
static Py_ssize_t g_lpix_cap = 0, g_lhint_cap = 0, g_lq_cap = 0;
static int32_t *g_pixbase = NULL; /* per hint: its pixel in the grid of rows gy0.. */
static Py_ssize_t g_pixbase_cap = 0;
static unsigned char *g_centre = NULL; /* adaptive_weights: the grey level of each hint */
static Py_ssize_t g_centre_cap = 0;

/*
 * The key of tap (hint i, quantised weight q): (q, disparity, i) compared lexicographically,
 * i.e. the highest weight, then the nearer hint, then the later one -- the order of the
 * numpy implementation's (q << 26 | rank) keys, without sorting the hints. The bits of a
 * positive finite double order like the double, so the key is one 128-bit unsigned integer
 * (hi, lo): q (< 2**31) | disparity bits (63) | i + 1 (32). Its low word identifies the hint
 * (0 = no key).
 */
static inline uint64_t tap_id(uint64_t dbits, Py_ssize_t i) { return (dbits << 32) | ((uint64_t)i + 1); }

static inline wkey_t tap_key(int64_t q, uint64_t dbits, Py_ssize_t i)
{
    const wkey_t key = {((uint64_t)q << 32) | (dbits >> 32), tap_id(dbits, i)};
    return key;
}

/* the larger of two keys, branch-free */
static inline wkey_t key_max(wkey_t a, wkey_t b)
{
    const uint64_t a_gt = (a.hi > b.hi) | ((a.hi == b.hi) & (a.lo > b.lo)), mask = 0 - a_gt;
    const wkey_t out = {(a.hi & mask) | (b.hi & ~mask), (a.lo & mask) | (b.lo & ~mask)};
    return out;
}

/*
 * List the taps that paint (quantised weight > 0, inside the image) in the order (k, hint),
 * with their pixel in the grid of rows gy0.. and their hint, branch-free (whether a tap
 * paints is unpredictable with adaptive weights); kstart[j] is
 * where offset slot j starts. Returns the number listed, or -1 when a weight is 2048 or more.
 * Inlined per (shared, wbytes), so the per-tap loop has no branch on them.
 */
HOT_INLINE Py_ssize_t list_taps(
    const int32_t *hy, const int32_t *hx, const void *weights, const int64_t *qs, const int32_t *ks, int nk,
    int patch, Py_ssize_t n, Py_ssize_t h, Py_ssize_t w, Py_ssize_t gy0, Py_ssize_t *kstart, const int shared,
    const int wbytes)
{
    int32_t *lpix = g_lpix, *lhint = g_lhint, *lq = g_lq;
    int bad = 0;
    Py_ssize_t m = 0;
    for (int j = 0; j < nk; j++) {
        const Py_ssize_t k = ks[j], dy = k / patch - patch / 2, dx = k % patch - patch / 2;
        const float *wf = (const float *)weights + k * n;
        const double *wd = (const double *)weights + k * n;
        kstart[j] = m;
        Py_ssize_t i = 0;
#ifdef __SSE2__
        if (!shared && wbytes == 4) {
            /* four hints at a time: the same quantised weights (cvtps rounds half to even, as
             * round_even_f, exactly for 0 <= w * 2**20 < 2**31; beyond, or NaN, it gives a
             * negative number: not painted, and >= 2048 is refused below) and the same tests;
             * the listing itself stays scalar and branch-free */
            const __m128 scale = _mm_set1_ps(1048576.0f), limit = _mm_set1_ps(2048.0f);
            const __m128i vdy = _mm_set1_epi32((int)dy), vdx = _mm_set1_epi32((int)dx), vh = _mm_set1_epi32((int)h),
                          vw = _mm_set1_epi32((int)w), minus1 = _mm_set1_epi32(-1), zero = _mm_setzero_si128(),
                          voff = _mm_set1_epi32((int)(dy * w + dx));
            __m128 badv = _mm_setzero_ps();
            const int32_t *pixbase = g_pixbase;
            for (; i + 4 <= n; i += 4) {
                const __m128 wt = _mm_loadu_ps(wf + i);
                badv = _mm_or_ps(badv, _mm_cmpge_ps(wt, limit));
                const __m128i q = _mm_cvtps_epi32(_mm_mul_ps(wt, scale));
                const __m128i y = _mm_add_epi32(_mm_loadu_si128((const __m128i *)(hy + i)), vdy);
                const __m128i x = _mm_add_epi32(_mm_loadu_si128((const __m128i *)(hx + i)), vdx);
                const __m128i in_y = _mm_and_si128(_mm_cmpgt_epi32(y, minus1), _mm_cmpgt_epi32(vh, y));
                const __m128i in_x = _mm_and_si128(_mm_cmpgt_epi32(x, minus1), _mm_cmpgt_epi32(vw, x));
                const __m128i ok = _mm_and_si128(_mm_cmpgt_epi32(q, zero), _mm_and_si128(in_y, in_x));
                const int mask = _mm_movemask_ps(_mm_castsi128_ps(ok));
                int32_t pv[4], qv[4];
                _mm_storeu_si128((__m128i *)pv, _mm_add_epi32(_mm_loadu_si128((const __m128i *)(pixbase + i)), voff));
                _mm_storeu_si128((__m128i *)qv, q);
                for (int l = 0; l < 4; l++) {
                    lpix[m] = pv[l];
                    lhint[m] = (int32_t)(i + l);
                    lq[m] = qv[l];
                    m += (mask >> l) & 1;
                }
            }
            bad |= _mm_movemask_ps(badv);
        }
#endif
        for (; i < n; i++) {
            const size_t y = (size_t)(hy[i] + dy), x = (size_t)(hx[i] + dx);  /* negative wraps to huge */
            int64_t q;
            if (shared)
                q = qs[k];
            else if (wbytes == 4) {
                q = round_even_f(wf[i] * 1048576.0f);
                bad |= wf[i] >= 2048.0f;
            } else {
                q = round_even(wd[i] * 1048576.0);
                bad |= wd[i] >= 2048.0;
            }
            const int paints = (q > 0) & (y < (size_t)h) & (x < (size_t)w);
            lpix[m] = (int32_t)((y - (size_t)gy0) * (size_t)w + x);  /* (y >= gy0 where it paints) */
            lhint[m] = (int32_t)i;
            lq[m] = (int32_t)q;
            m += paints;
        }
    }
    kstart[nk] = m;
    return bad ? -1 : m;
}

static PyObject *k_winners(PyObject *self, PyObject *args)
{
    PyObject *o_hy, *o_hx, *o_d, *o_w, *result = NULL;
    int shared, patch, wbytes;
    Py_ssize_t h, w;
    if (!PyArg_ParseTuple(args, "OOOOiiinn", &o_hy, &o_hx, &o_d, &o_w, &wbytes, &shared, &patch, &h, &w))
        return NULL;
    if (patch < 1 || patch > 9 || (wbytes != 4 && wbytes != 8) || h < 0 || w < 0 || h * w >= ((Py_ssize_t)1 << 31)) {
        PyErr_Format(PyExc_ValueError, "_kernels.winners: patch size must be 1..9, weights 4 or 8 bytes and the image "
                     "below 2**31 pixels, got %d, %d, %zdx%zd", patch, wbytes, h, w);
        return NULL;
    }
    Py_buffer bhy, bhx, bd, bw;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        return NULL;
    const Py_ssize_t n = bhy.len / 4, p2 = (Py_ssize_t)patch * patch;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto r0;
    if (get_buf(o_d, &bd, 8, n, 0, "disparity") < 0)
        goto r1;
    if (get_buf(o_w, &bw, wbytes, shared ? p2 : p2 * n, 0, "weights") < 0)
        goto r2;
    if (n >= ((Py_ssize_t)1 << 31) - 1) {
        PyErr_SetString(PyExc_ValueError, "_kernels.winners: fewer than 2**31 - 1 hints, please");
        goto r3;
    }
    if (grow((void **)&g_lpix, &g_lpix_cap, p2 * n, sizeof(int32_t)) < 0 ||
        grow((void **)&g_lhint, &g_lhint_cap, p2 * n, sizeof(int32_t)) < 0 ||
        grow((void **)&g_lq, &g_lq_cap, p2 * n, sizeof(int32_t)) < 0)
        goto r3;
    {
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        const uint64_t *dbits = (const uint64_t *)bd.buf;
        Py_ssize_t ymin = h, ymax = -1;
        for (Py_ssize_t i = 0; i < n; i++) {  /* positive finite disparities: their bits order like them */
            if (dbits[i] - 1 >= 0x7FEFFFFFFFFFFFFFull) {
                PyErr_SetString(PyExc_ValueError, "_kernels.winners: disparities must be finite and > 0");
                goto r3;
            }
            ymin = hy[i] < ymin ? hy[i] : ymin;
            ymax = hy[i] > ymax ? hy[i] : ymax;
        }
        /* the grid: the rows the patches reach (16 bytes a pixel) */
        const Py_ssize_t gy0 = ymin - patch / 2 > 0 ? ymin - patch / 2 : 0;
        const Py_ssize_t gy1 = ymax + patch / 2 + 1 < h ? ymax + patch / 2 + 1 : h;
        const Py_ssize_t size = gy1 > gy0 ? (gy1 - gy0) * w : 0;
        if (size > g_best_cap) {  /* a new grid is all zero: calloc */
            wkey_t *p = (wkey_t *)calloc((size_t)(size + size / 4 + 1), sizeof(wkey_t));
            if (!p) {
                PyErr_NoMemory();
                goto r3;
            }
            free(g_best);
            g_best = p;
            g_best_cap = size + size / 4 + 1;
        }
        if (!shared && wbytes == 4) {
            if (grow((void **)&g_pixbase, &g_pixbase_cap, n, sizeof(int32_t)) < 0)
                goto r3;
            for (Py_ssize_t i = 0; i < n; i++)
                g_pixbase[i] = (int32_t)((hy[i] - gy0) * w + hx[i]);
        }
        int64_t qs[81];
        int32_t ks[81];
        int nk = 0;
        for (Py_ssize_t k = 0; k < p2; k++) {
            qs[k] = !shared ? 1 : wbytes == 4 ? round_even_f(((const float *)bw.buf)[k] * 1048576.0f)
                                              : round_even(((const double *)bw.buf)[k] * 1048576.0);
            if (qs[k] >= ((int64_t)1 << 31)) {
                PyErr_SetString(PyExc_ValueError, "_kernels.winners: tap weights must be below 2048");
                goto r3;
            }
            if (qs[k] > 0)  /* (a shared weight that rounds to 0 never paints) */
                ks[nk++] = (int32_t)k;
        }
        /* The taps that paint are listed in the order (k, hint), then their keys are
         * scatter-maxed into the grid, then every listed tap whose key is its pixel's maximum
         * is emitted, in list order, and its pixel cleared for the next call (keys are unique,
         * so each painted pixel has exactly one winner). Each loop is short and branch-free,
         * so many of its grid accesses are in flight at once; for one offset the pixels of
         * successive hints come in raster order, close together. */
        wkey_t *best = g_best;
        Py_ssize_t kstart[82];
        const Py_ssize_t m = shared ? list_taps(hy, hx, bw.buf, qs, ks, nk, patch, n, h, w, gy0, kstart, 1, 8)
                             : wbytes == 4 ? list_taps(hy, hx, bw.buf, qs, ks, nk, patch, n, h, w, gy0, kstart, 0, 4)
                                           : list_taps(hy, hx, bw.buf, qs, ks, nk, patch, n, h, w, gy0, kstart, 0, 8);
        if (m < 0) {
            PyErr_SetString(PyExc_ValueError, "_kernels.winners: tap weights must be below 2048");
            goto r3;
        }
        Py_ssize_t nt = 0;
        for (Py_ssize_t e = 0; e < m; e++) {
            const int32_t i = g_lhint[e];
            wkey_t *slot = best + g_lpix[e];
            PREFETCH(best + g_lpix[e + PREFETCH_AHEAD < m ? e + PREFETCH_AHEAD : e]);
            *slot = key_max(tap_key(g_lq[e], dbits[i], i), *slot);
        }
        for (int j = 0; j < nk; j++) {
            const int64_t k = ks[j];
            for (Py_ssize_t e = kstart[j]; e < kstart[j + 1]; e++) {
                const int32_t pix = g_lpix[e], i = g_lhint[e];
                PREFETCH(best + g_lpix[e + PREFETCH_AHEAD < m ? e + PREFETCH_AHEAD : e]);
                const uint64_t won = best[pix].lo == tap_id(dbits[i], i), keep = won - 1;
                best[pix].hi &= keep;
                best[pix].lo &= keep;
                g_lhint[nt] = i;  /* the winners, in place: nt <= e */
                g_lq[nt] = (int32_t)k;
                nt += (Py_ssize_t)won;
            }
        }
        /* as two bytearrays of int64 (hint, k), of exactly their size */
        PyObject *bh = PyByteArray_FromStringAndSize(NULL, nt * 8), *bk = PyByteArray_FromStringAndSize(NULL, nt * 8);
        if (bh && bk) {
            int64_t *oh = (int64_t *)PyByteArray_AS_STRING(bh), *ok = (int64_t *)PyByteArray_AS_STRING(bk);
            for (Py_ssize_t e = 0; e < nt; e++) {
                oh[e] = g_lhint[e];
                ok[e] = g_lq[e];
            }
            result = PyTuple_Pack(2, bh, bk);
        }
        Py_XDECREF(bh);
        Py_XDECREF(bk);
    }
r3:
    PyBuffer_Release(&bw);
r2:
    PyBuffer_Release(&bd);
r1:
    PyBuffer_Release(&bhx);
r0:
    PyBuffer_Release(&bhy);
    return result;
}

/* ------------------------------------------------------------------ render */
enum { SPL = 1, FRONT0 = 2, FRONT1 = 4 };
enum { MAX_RUNS = 128 };           /* more runs of rows than this: the counting sort */
enum { MAX_CHUNKS = 64, CHUNKS_PER_THREAD = 8 }; /* render: the chunks of rows its threads take */

/* The scratch of one thread of render. */
struct scratch {
    /* the visiting arrays: per contribution of the row being rendered, in contribution order */
    int32_t *col;           /* floor column of the target */
    int32_t *ref;           /* column of the reference pixel */
    double *beta;           /* weight of the ceil column */
    double *d;              /* disparity */
    float *v;               /* value, C channels */
    unsigned char *flags;   /* SPL, FRONT0, FRONT1 */
    int32_t *occ_list;      /* the contributions whose reference pixel re-projects the target */
    Py_ssize_t col_cap, ref_cap, beta_cap, d_cap, v_cap, flags_cap, occ_cap;
    /* per target column of the row being rendered (clean between rows: only touched entries are reset) */
    double *front;          /* dmax, F0 weight, F1 weight, F0 values x C, F1 values x C */
    double *back;           /* B0 weight, B1 weight, B0 values x C, B1 values x C (the occluded layer) */
    unsigned char *seen;    /* bit0 touched, bit1 has occluded contributions */
    int32_t *touched;       /* the columns the row's contributions reach */
    Py_ssize_t cols_cap, cols_stride;
};
static struct scratch g_scratch[MAX_THREADS];
static Py_ssize_t *g_rows = NULL; /* counting sort: start of each row */
static Py_ssize_t g_rows_cap = 0;
static int32_t *g_order = NULL;   /* counting sort: the painted pixels row by row */
static Py_ssize_t g_order_cap = 0;
static Py_ssize_t *g_rowcount = NULL; /* painted pixels per row */
static Py_ssize_t g_rowcount_cap = 0;

static int grow_columns(struct scratch *s, Py_ssize_t wp, Py_ssize_t C)
{
    const Py_ssize_t fs = 3 + 2 * C, bs = 2 + 2 * C;
    if (wp + 1 <= s->cols_cap && fs == s->cols_stride)
        return 0;
    free(s->front);
    free(s->back);
    free(s->seen);
    free(s->touched);
    s->cols_cap = wp + 1;
    s->cols_stride = fs;
    s->front = (double *)malloc((size_t)(s->cols_cap * fs) * sizeof(double));
    s->back = (double *)calloc((size_t)(s->cols_cap * bs), sizeof(double));
    s->seen = (unsigned char *)calloc((size_t)s->cols_cap, 1);
    s->touched = (int32_t *)malloc((size_t)(2 * s->cols_cap) * sizeof(int32_t));
    if (!s->front || !s->back || !s->seen || !s->touched) {
        free(s->front);
        free(s->back);
        free(s->seen);
        free(s->touched);
        s->front = s->back = NULL;
        s->seen = NULL;
        s->touched = NULL;
        s->cols_cap = s->cols_stride = 0;
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t c = 0; c < s->cols_cap; c++) {
        double *a = s->front + c * fs;
        a[0] = -INFINITY;
        for (Py_ssize_t q = 1; q < fs; q++)
            a[q] = 0.0;
    }
    return 0;
}

/* room for `per_row` contributions in one row, `wp` columns and C channels */
static int grow_scratch(struct scratch *s, Py_ssize_t per_row, Py_ssize_t wp, Py_ssize_t C)
{
    if (grow((void **)&s->col, &s->col_cap, per_row, sizeof(int32_t)) < 0 ||
        grow((void **)&s->ref, &s->ref_cap, per_row, sizeof(int32_t)) < 0 ||
        grow((void **)&s->beta, &s->beta_cap, per_row, sizeof(double)) < 0 ||
        grow((void **)&s->d, &s->d_cap, per_row, sizeof(double)) < 0 ||
        grow((void **)&s->v, &s->v_cap, per_row * C, sizeof(float)) < 0 ||
        grow((void **)&s->flags, &s->flags_cap, per_row, 1) < 0 ||
        grow((void **)&s->occ_list, &s->occ_cap, per_row, sizeof(int32_t)) < 0)
        return -1;
    return grow_columns(s, wp, C);
}

static inline void fill_floats(float *dst, Py_ssize_t count, float value)
{
    if (value == 0.0f) {
        memset(dst, 0, (size_t)count * sizeof(float));
        return;
    }
    for (Py_ssize_t i = 0; i < count; i++)
        dst[i] = value;
}

/*
 * One row of the pair: the contributions [0, o1) of the visiting arrays of `s` land in this
 * row of the target view, and their reference pixels are in this row of the reference view.
 * Writes the whole row of every output plane (blank: it is blank already). C is a literal at
 * the hot call sites (inlined).
 */
HOT_INLINE void render_row(
    struct scratch *s, Py_ssize_t o1, const Py_ssize_t C, Py_ssize_t wp, int blank, int do_occ, double margin,
    double fill, float *left, float *right, float *cov, unsigned char *lmask, unsigned char *occm)
{
    const Py_ssize_t fs = 3 + 2 * C, bs = 2 + 2 * C;
    double *front = s->front, *back = s->back;
    unsigned char *seen = s->seen;
    int32_t *touched = s->touched;
    const int32_t *col = s->col, *ref = s->ref;
    const double *vbeta = s->beta, *vd = s->d;
    const float *vv = s->v;
    unsigned char *vf = s->flags;
    int32_t *occ_list = s->occ_list;
    Py_ssize_t n_occ = 0;

    if (!blank) {  /* the blank row, while the row is in cache */
        fill_floats(left, wp * C, (float)fill);
        fill_floats(right, wp * C, (float)fill);
        memset(cov, 0, (size_t)wp * sizeof(float));
        memset(lmask, 0, (size_t)wp);
        memset(occm, 0, (size_t)wp);
    }
    if (o1 == 0)
        return;

    /* 1. the columns reached (touched list, branch-free) and the largest disparity in each */
    Py_ssize_t nt = 0;
    for (Py_ssize_t o = 0; o < o1; o++) {
        const int32_t c = col[o];
        const int spl = vbeta[o] > 0.0;
        const double d = vd[o];
        touched[nt] = c;
        nt += !(seen[c] & 1);
        seen[c] |= 1;
        double *a = front + c * fs;
        a[0] = d > a[0] ? d : a[0];
        if (spl) {
            touched[nt] = c + 1;
            nt += !(seen[c + 1] & 1);
            seen[c + 1] |= 1;
            a += fs;
            a[0] = d > a[0] ? d : a[0];
        }
        vf[o] = (unsigned char)(spl ? SPL : 0);
    }

    /* 2. foreground (within the margin of the largest disparity) and occluded sums, each
     * side (floor F0 / B0, ceil F1 / B1) in contribution order */
    for (Py_ssize_t o = 0; o < o1; o++) {
        const int32_t c = col[o];
        const double d = vd[o], b = vbeta[o];
        const float *v = vv + o * C;
        unsigned char f = vf[o];
        double *a = front + c * fs;
        const double w0 = 1.0 - b;
        if (!do_occ || d >= a[0] - margin) {
            f |= FRONT0;
            a[1] += w0;
            for (Py_ssize_t q = 0; q < C; q++)
                a[3 + q] += w0 * (double)v[q];
        } else {
            double *z = back + c * bs;
            seen[c] |= 2;
            z[0] += w0;
            for (Py_ssize_t q = 0; q < C; q++)
                z[2 + q] += w0 * (double)v[q];
        }
        if (f & SPL) {
            a += fs;
            if (!do_occ || d >= a[0] - margin) {
                f |= FRONT1;
                a[2] += b;
                for (Py_ssize_t q = 0; q < C; q++)
                    a[3 + C + q] += b * (double)v[q];
            } else {
                double *z = back + (c + 1) * bs;
                seen[c + 1] |= 2;
                z[1] += b;
                for (Py_ssize_t q = 0; q < C; q++)
                    z[2 + C + q] += b * (double)v[q];
            }
        } else {
            f |= FRONT1;
        }
        /* the reference view: a painted pixel shows its value, unless its own target position
         * (the column nearer to x - d) belongs to a nearer surface (then after step 3) */
        const int32_t li = ref[o];
        if ((f >> (2 - (b <= 0.5))) & 1) {  /* FRONT0 if b <= 0.5 else FRONT1 (no branch on b) */
            for (Py_ssize_t q = 0; q < C; q++)
                left[li * C + q] = v[q];
        } else {
            occ_list[n_occ++] = (int32_t)o;
        }
        lmask[li] = 1;
    }

    /* 3. the target pixels: F / max(wF, 1) + (1 - min(wF, 1)) * B, B = the occluded layer over
     * the fill (or the fill itself); then the column is clean again */
    for (Py_ssize_t j = 0; j < nt; j++) {
        const int32_t c = touched[j];
        double *a = front + c * fs;
        const double wsum = a[1] + a[2];
        const double norm = wsum > 1.0 ? wsum : 1.0, unc = 1.0 - (wsum < 1.0 ? wsum : 1.0);
        float *out = right + c * C;
        if (seen[c] & 2) {
            double *z = back + c * bs;
            const double wb = z[0] + z[1];
            const double normb = wb > 1.0 ? wb : 1.0, uncb = 1.0 - (wb < 1.0 ? wb : 1.0);
            for (Py_ssize_t q = 0; q < C; q++) {
                const double below = (z[2 + q] + z[2 + C + q]) / normb + fill * uncb;
                out[q] = (float)((a[3 + q] + a[3 + C + q]) / norm + below * unc);
            }
            const double cv = wsum + wb;
            cov[c] = (float)(cv < 1.0 ? cv : 1.0);
            for (Py_ssize_t q = 0; q < bs; q++)
                z[q] = 0.0;
        } else if (wsum > 1.0) {
            for (Py_ssize_t q = 0; q < C; q++)
                out[q] = (float)((a[3 + q] + a[3 + C + q]) / wsum);  /* (covered: unc = 0, + fill * 0 changes nothing) */
            cov[c] = 1.0f;
        } else {  /* (x / 1 = x: most pixels need no division) */
            for (Py_ssize_t q = 0; q < C; q++) {
                double x = a[3 + q] + a[3 + C + q];
                if (fill != 0.0)
                    x += fill * unc;
                out[q] = (float)x;
            }
            cov[c] = (float)wsum;
        }
        a[0] = -INFINITY;
        for (Py_ssize_t q = 1; q < fs; q++)
            a[q] = 0.0;
        seen[c] = 0;
    }

    /* 4. the painted pixels whose own target position belongs to a nearer surface show what
     * the target shows at x - d (the two columns interpolated, in float32) */
    for (Py_ssize_t e = 0; e < n_occ; e++) {
        const int32_t o = occ_list[e], li = ref[o], c = col[o];
        /* the ceil column; without one (beta 0, weight 0) any finite value gives the same sum */
        const int32_t c1 = c + 1 < wp ? c + 1 : c;
        const float ob = (float)vbeta[o];
        for (Py_ssize_t q = 0; q < C; q++) {
            const float x0 = (1.0f - ob) * right[c * C + q];
            const float x1 = ob * right[c1 * C + q];
            left[li * C + q] = x0 + x1;
        }
        occm[li] = 1;
    }
}

/* the painted pixels, as render gets them */
struct painted {
    const int32_t *py, *px;
    const double *pd;
    const float *pv;
    Py_ssize_t C, pad_left, wp;
    int splat, pad;
};

/*
 * Put painted pixel j at position o of the visiting arrays of `s`: its landing column (floor
 * of t = x + P - d, or the nearest column without splatting), the weight of the next column,
 * its disparity, value and reference column. Returns o + 1, or o when it is not drawn (left
 * of the view with padding off), or -1 when it falls outside the view.
 */
HOT_INLINE Py_ssize_t visit(struct scratch *s, const struct painted *src, Py_ssize_t j, Py_ssize_t o)
{
    const double d = src->pd[j];
    const int64_t xr = (int64_t)src->px[j] + src->pad_left;
    const double t = (double)xr - d;
    if (!(src->pad || t >= 0))
        return o;
    const double c0 = src->splat ? floor_fast(t) : (double)round_even(t);
    const double beta = src->splat ? t - c0 : 0.0;
    if (!(c0 >= 0) || c0 + (beta > 0) >= (double)src->wp || xr < 0 || xr >= src->wp)
        return -1;
    s->col[o] = (int32_t)c0;
    s->ref[o] = (int32_t)xr;
    s->beta[o] = beta;
    s->d[o] = d;
    for (Py_ssize_t q = 0; q < src->C; q++)
        s->v[o * src->C + q] = src->pv[j * src->C + q];
    return o + 1;
}

/* What the threads of one render call share: the painted pixels, the planes, and the chunks
 * of rows, which the threads take in turn (a thread that starts late, or whose core is busy,
 * takes fewer). */
struct render_job {
    const struct painted *src;
    int merge;                  /* the painted pixels are `runs` runs of non-decreasing rows */
    Py_ssize_t runs;
    const Py_ssize_t *run_start, *run_end;
    const Py_ssize_t *row_end;  /* (counting sort) row y's pixels are order[row_end[y - 1] .. row_end[y]) */
    const int32_t *order;
    int blank, do_occ;
    double margin, fill;
    float *left, *right, *cov;
    unsigned char *lmask, *occm;
    Py_ssize_t n_chunks, chunk_start[MAX_CHUNKS + 1];
    Py_ssize_t next;            /* the next chunk to take */
    int failed;                 /* a painted pixel falls outside the view */
};

/* the first index in [lo, hi) of the non-decreasing py with py[j] >= y */
static Py_ssize_t first_row_at(const int32_t *py, Py_ssize_t lo, Py_ssize_t hi, Py_ssize_t y)
{
    while (lo < hi) {
        const Py_ssize_t mid = lo + (hi - lo) / 2;
        if (py[mid] < y)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* Rows [y0, y1) of the pair, into scratch `s`. Returns -1 when a painted pixel falls outside the view. */
static int render_rows(const struct render_job *job, struct scratch *s, Py_ssize_t y0, Py_ssize_t y1)
{
    const struct painted *src = job->src;
    const int32_t *py = src->py;
    const Py_ssize_t wp = src->wp, C = src->C;
    float *left = job->left, *right = job->right, *cov = job->cov;
    unsigned char *lmask = job->lmask, *occm = job->occm;
    Py_ssize_t cur[MAX_RUNS];   /* (merge) each run's cursor: its first pixel at row y or below */
    if (job->merge)
        for (Py_ssize_t r = 0; r < job->runs; r++)
            cur[r] = first_row_at(py, job->run_start[r], job->run_end[r], y0);
    for (Py_ssize_t y = y0; y < y1; y++) {
        Py_ssize_t o1 = 0;
        if (job->blank && (y - y0) % BLANK_ROWS == 0) {
            /* the next rows of every plane, blanked just before they are painted (the lines
             * are then in cache when the painted pixels are written): memset where it can
             * (the C library's is the fastest way to write memory: twice an SSE2 streaming
             * loop's rate on the project's machine), else the fill's float stores */
            const Py_ssize_t p0 = y * wp, count = ((y + BLANK_ROWS < y1 ? y + BLANK_ROWS : y1) - y) * wp;
            if (job->fill == 0.0) {
                memset(left + p0 * C, 0, (size_t)(count * C) * sizeof(float));
                memset(right + p0 * C, 0, (size_t)(count * C) * sizeof(float));
            } else {
                fill_floats(left + p0 * C, count * C, (float)job->fill);
                fill_floats(right + p0 * C, count * C, (float)job->fill);
            }
            memset(cov + p0, 0, (size_t)count * sizeof(float));
            memset(lmask + p0, 0, (size_t)count);
            memset(occm + p0, 0, (size_t)count);
        }
        if (job->merge) {
            for (Py_ssize_t r = 0; r < job->runs; r++) {
                Py_ssize_t j = cur[r];
                for (; j < job->run_end[r] && py[j] == y; j++)
                    if ((o1 = visit(s, src, j, o1)) < 0)
                        return -1;
                cur[r] = j;
            }
        } else {
            for (Py_ssize_t e = y ? job->row_end[y - 1] : 0; e < job->row_end[y]; e++)
                if ((o1 = visit(s, src, job->order[e], o1)) < 0)
                    return -1;
        }
        const Py_ssize_t p = y * wp;
        const int blank = job->blank, do_occ = job->do_occ;
        const double margin = job->margin, fill = job->fill;
        if (C == 3)
            render_row(s, o1, 3, wp, blank, do_occ, margin, fill, left + p * 3, right + p * 3, cov + p, lmask + p,
                       occm + p);
        else if (C == 1)
            render_row(s, o1, 1, wp, blank, do_occ, margin, fill, left + p, right + p, cov + p, lmask + p, occm + p);
        else
            render_row(s, o1, C, wp, blank, do_occ, margin, fill, left + p * C, right + p * C, cov + p, lmask + p,
                       occm + p);
    }
    return 0;
}

/* one thread's part of a render call: chunks of rows, taken in turn until none is left */
struct render_worker {
    struct render_job *job;
    struct scratch *s;
};

static void *render_chunks(void *arg)
{
    struct render_worker *w = (struct render_worker *)arg;
    struct render_job *job = w->job;
    for (;;) {
        const Py_ssize_t c = CLAIM(&job->next);
        if (c >= job->n_chunks)
            break;
        if (render_rows(job, w->s, job->chunk_start[c], job->chunk_start[c + 1]) < 0)
            SET_FLAG(&job->failed);
    }
    return NULL;
}

/*
 * Steps 3-5 of the projector, and step 6: every pixel of the five output planes is written
 * (left and right the fill where nothing is painted, coverage and masks 0), so they may be
 * uninitialised. The painted pixels arrive in the order (k, hint); the pair is rendered row
 * by row with per-column accumulators (render_row), each row's contributions visited in that
 * order: a target pixel only receives contributions from its own row, and sums them in the
 * numpy implementation's order. So rows are independent: with threads > 1 the rows are cut
 * into chunks of about equal work, which the threads take in turn, each with its own scratch
 * (the same sums in the same order: the result does not depend on the threads).
 */
static PyObject *k_render(PyObject *self, PyObject *args)
{
    PyObject *o_py, *o_px, *o_pd, *o_pv, *o_left, *o_right, *o_cov, *o_lmask, *o_occ;
    int channels, do_splat, do_pad, do_occ, threads;
    Py_ssize_t pad_left, wp, hp;
    double margin, fill;
    if (!PyArg_ParseTuple(args, "OOOOinnniiiddOOOOOi", &o_py, &o_px, &o_pd, &o_pv, &channels, &pad_left, &wp, &hp,
                          &do_splat, &do_pad, &do_occ, &margin, &fill, &o_left, &o_right, &o_cov, &o_lmask, &o_occ,
                          &threads))
        return NULL;
    if (channels < 1 || hp < 0 || wp < 0 || hp * wp >= ((Py_ssize_t)1 << 31) || threads < 1) {
        PyErr_SetString(PyExc_ValueError, "_kernels.render: channels and threads must be >= 1 and the padded view "
                                          "have fewer than 2**31 pixels");
        return NULL;
    }
    Py_buffer bpy, bpx, bpd, bpv, bl, br, bc, bm, bo;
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
    if (get_buf(o_left, &bl, 4, size * C, 1, "left") < 0)
        goto r3;
    if (get_buf(o_right, &br, 4, size * C, 1, "right") < 0)
        goto r4;
    if (get_buf(o_cov, &bc, 4, size, 1, "coverage") < 0)
        goto r5;
    if (get_buf(o_lmask, &bm, 1, size, 1, "left_mask") < 0)
        goto r6;
    if (get_buf(o_occ, &bo, 1, size, 1, "occluded") < 0)
        goto r7;
    if (grow((void **)&g_rows, &g_rows_cap, hp + 1, sizeof(Py_ssize_t)) < 0 ||
        grow((void **)&g_rowcount, &g_rowcount_cap, hp + 1, sizeof(Py_ssize_t)) < 0)
        goto r8;
    {
        const struct painted src = {(const int32_t *)bpy.buf, (const int32_t *)bpx.buf, (const double *)bpd.buf,
                                    (const float *)bpv.buf, C, pad_left, wp, do_splat, do_pad};
        const int32_t *py = src.py;
        /* The contributions of row y, in contribution order, are visited into the start of the
         * visiting arrays, then rendered. For hints in raster order the painted pixels are a
         * few runs of non-decreasing rows (one per offset k), and row y's contributions are
         * each run's row-y stretch in turn: a cursor per run, no sort. Otherwise (more than
         * MAX_RUNS runs) a stable counting sort by row orders them. */
        Py_ssize_t runs = m > 0, run_start[MAX_RUNS], run_end[MAX_RUNS];
        Py_ssize_t *count = g_rowcount;
        memset(count, 0, (size_t)(hp + 1) * sizeof(Py_ssize_t));
        for (Py_ssize_t j = 0; j < m; j++) {
            if (py[j] < 0 || py[j] >= hp) {
                PyErr_SetString(PyExc_ValueError, "_kernels.render: a painted row falls outside the padded view");
                goto r8;
            }
            count[py[j]]++;
            if (j > 0 && py[j] < py[j - 1]) {
                if (runs < MAX_RUNS)
                    run_end[runs - 1] = run_start[runs] = j;
                runs++;
            }
        }
        const int merge = runs <= MAX_RUNS;
        Py_ssize_t *row_end = g_rows;
        if (merge && runs) {
            run_start[0] = 0;
            run_end[runs - 1] = m;
        } else if (!merge) {
            if (grow((void **)&g_order, &g_order_cap, m, sizeof(int32_t)) < 0)
                goto r8;
            row_end[0] = 0;
            for (Py_ssize_t y = 0; y < hp; y++)
                row_end[y + 1] = row_end[y] + count[y];  /* row_end[y]: where row y starts */
            for (Py_ssize_t j = 0; j < m; j++)
                g_order[row_end[py[j]]++] = (int32_t)j;  /* row_end[y]: where row y ends */
        }
        Py_ssize_t per_row = 1;
        for (Py_ssize_t y = 0; y < hp; y++)
            per_row = count[y] > per_row ? count[y] : per_row;
        /* the threads, and the chunks of rows they take: about equal work each, a painted
         * pixel counted as 16 pixels of the planes; a few chunks per thread */
        Py_ssize_t nt = threads < MAX_THREADS ? threads : MAX_THREADS;
#ifndef VPP_THREADS
        nt = 1;
#endif
        struct render_job job;
        job.src = &src;
        job.merge = merge;
        job.runs = merge ? runs : 0;
        job.run_start = run_start;
        job.run_end = run_end;
        job.row_end = row_end;
        job.order = g_order;
        /* Few painted pixels (fewer than one per 16 pixels of the pair): the planes are
         * blanked BLANK_ROWS rows at a time just before those rows are painted, and each row
         * only writes what is painted; otherwise each row is blanked as it is rendered. */
        job.blank = m < size / 16;
        job.do_occ = do_occ;
        job.margin = margin;
        job.fill = fill;
        job.left = (float *)bl.buf;
        job.right = (float *)br.buf;
        job.cov = (float *)bc.buf;
        job.lmask = (unsigned char *)bm.buf;
        job.occm = (unsigned char *)bo.buf;
        job.next = 0;
        job.failed = 0;
        Py_ssize_t chunks = nt == 1 ? 1 : CHUNKS_PER_THREAD * nt;
        chunks = chunks < MAX_CHUNKS ? chunks : MAX_CHUNKS;
        chunks = chunks < hp ? chunks : (hp > 0 ? hp : 1);
        {
            const double total = 16.0 * (double)m + (double)size;
            Py_ssize_t y = 0;
            double work = 0.0;
            job.chunk_start[0] = 0;
            for (Py_ssize_t c = 0; c < chunks; c++) {
                const double goal = total * (double)(c + 1) / (double)chunks;
                if (c == chunks - 1)
                    y = hp;
                else
                    for (; y < hp && work + 16.0 * (double)count[y] + (double)wp <= goal; y++)
                        work += 16.0 * (double)count[y] + (double)wp;
                job.chunk_start[c + 1] = y;
            }
            job.n_chunks = chunks;
        }
        struct render_worker workers[MAX_THREADS];
        for (Py_ssize_t i = 0; i < nt; i++) {
            if (grow_scratch(&g_scratch[i], per_row, wp, C) < 0)
                goto r8;
            workers[i].job = &job;
            workers[i].s = &g_scratch[i];
        }
        run_with_helpers(nt, render_chunks, workers, sizeof(struct render_worker));
        ok = !job.failed;
    }
    if (!ok)
        PyErr_SetString(PyExc_ValueError, "_kernels.render: a painted pixel falls outside the padded view");
r8:
    PyBuffer_Release(&bo);
r7:
    PyBuffer_Release(&bm);
r6:
    PyBuffer_Release(&bc);
r5:
    PyBuffer_Release(&br);
r4:
    PyBuffer_Release(&bl);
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

/* ------------------------------------------------------------------ adaptive weights */
/*
 * adaptive_weights(grey, y0, hy, hx, table, patch, h, w, out): the adaptive pattern's tap
 * weights from the rounded grey levels of the rows y0.. of an (h, w) image (grey: uint8,
 * rows of w): out[k, i] = table[k, |grey(p) - grey(c)|] for the tap p = hint i + offset k
 * inside the image, 0 outside (c: the hint). table (P², 257) float32, out (P², n) float32,
 * hy, hx int32. The values of numpy's band path in pattern.py (a lookup, no arithmetic), one
 * pass per offset, hints far enough from the border without any test.
 */
struct adaptive_job {
    const unsigned char *grey, *centre;
    const int32_t *hy, *hx, *pix;
    const float *table;
    float *out;
    Py_ssize_t n, y0, gh, h, w;
    int patch, bad;
};

/* item k: the weights of offset k for every hint */
static void adaptive_item(void *ctx, Py_ssize_t k)
{
    struct adaptive_job *job = (struct adaptive_job *)ctx;
    const Py_ssize_t patch = job->patch, r = patch / 2, n = job->n, w = job->w, h = job->h, y0 = job->y0,
                     gh = job->gh;
    const Py_ssize_t dy = k / patch - r, dx = k % patch - r, off = dy * w + dx;
    const unsigned char *grey = job->grey, *centre = job->centre;
    const int32_t *pix = job->pix, *hy = job->hy, *hx = job->hx;
    const float *restrict tk = job->table + k * 257;
    float *restrict ok = job->out + k * n;
    for (Py_ssize_t i = 0; i < n; i++) {
        const int32_t pc = pix[i];
        if (pc >= 0) {
            const int dg = (int)grey[pc + off] - (int)centre[i], sign = dg >> 31;
            ok[i] = tk[(dg ^ sign) - sign];  /* |dg|, without a branch (unpredictable) */
        } else {  /* near the border: taps outside the image get 0 */
            const Py_ssize_t y = hy[i] + dy, x = hx[i] + dx;
            if (y < 0 || y >= h || x < 0 || x >= w) {
                ok[i] = 0.0f;
                continue;
            }
            if (y < y0 || y >= y0 + gh) {  /* inside the image, outside the grey rows */
                SET_FLAG(&job->bad);
                return;
            }
            const int g = grey[(y - y0) * w + x], c = grey[(hy[i] - y0) * w + hx[i]];
            ok[i] = tk[g > c ? g - c : c - g];
        }
    }
}

static PyObject *k_adaptive_weights(PyObject *self, PyObject *args)
{
    PyObject *o_grey, *o_hy, *o_hx, *o_table, *o_out, *result = NULL;
    Py_ssize_t y0, h, w;
    int patch, threads;
    if (!PyArg_ParseTuple(args, "OnOOOinnOi", &o_grey, &y0, &o_hy, &o_hx, &o_table, &patch, &h, &w, &o_out, &threads))
        return NULL;
    if (patch < 1 || patch > 9 || (patch & 1) == 0 || h < 1 || w < 1 || y0 < 0 || h * w >= ((Py_ssize_t)1 << 31)) {
        PyErr_SetString(PyExc_ValueError, "_kernels.adaptive_weights: odd patch size 1..9 and an image below 2**31 pixels");
        return NULL;
    }
    Py_buffer bg, bhy, bhx, bt, bo;
    const Py_ssize_t p2 = (Py_ssize_t)patch * patch, r = patch / 2;
    if (get_buf(o_grey, &bg, 1, -1, 0, "grey") < 0)
        return NULL;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        goto r0;
    const Py_ssize_t n = bhy.len / 4, gh = bg.len / w;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto r1;
    if (get_buf(o_table, &bt, 4, p2 * 257, 0, "table") < 0)
        goto r2;
    if (get_buf(o_out, &bo, 4, p2 * n, 1, "out") < 0)
        goto r3;
    if (bg.len != gh * w || y0 + gh > h) {
        PyErr_SetString(PyExc_ValueError, "_kernels.adaptive_weights: grey must be whole rows of the image");
        goto r4;
    }
    {
        const unsigned char *grey = (const unsigned char *)bg.buf;
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        const float *table = (const float *)bt.buf;
        float *out = (float *)bo.buf;
        if (grow((void **)&g_pixbase, &g_pixbase_cap, n, sizeof(int32_t)) < 0)
            goto r4;
        int32_t *pix = g_pixbase;  /* per hint: its pixel in grey, or -1: near the border (tested per tap) */
        for (Py_ssize_t i = 0; i < n; i++) {
            const Py_ssize_t y = hy[i], x = hx[i];
            if (y < y0 || y >= y0 + gh || x < 0 || x >= w) {
                PyErr_SetString(PyExc_ValueError, "_kernels.adaptive_weights: a hint outside the grey rows");
                goto r4;
            }
            const int interior = y - r >= y0 && y + r < y0 + gh && x - r >= 0 && x + r < w;
            pix[i] = interior ? (int32_t)((y - y0) * w + x) : -1;
        }
        if (grow((void **)&g_centre, &g_centre_cap, n, 1) < 0)
            goto r4;
        unsigned char *centre = g_centre;
        for (Py_ssize_t i = 0; i < n; i++)
            centre[i] = grey[(hy[i] - y0) * w + hx[i]];
        struct adaptive_job job = {grey, centre, hy, hx, pix, table, out, n, y0, gh, h, w, patch, 0};
        parallel_items(threads, p2, adaptive_item, &job);
        if (job.bad) {
            PyErr_SetString(PyExc_ValueError, "_kernels.adaptive_weights: a tap inside the image but "
                            "outside the grey rows");
            goto r4;
        }
        result = Py_None;
        Py_INCREF(result);
    }
r4:
    PyBuffer_Release(&bo);
r3:
    PyBuffer_Release(&bt);
r2:
    PyBuffer_Release(&bhx);
r1:
    PyBuffer_Release(&bhy);
r0:
    PyBuffer_Release(&bg);
    return result;
}

/*
 * tap_pixels(image, hy, hx, patch, out): the pixels of every tap, offset-major: out[k * n + i]
 * is the C-channel float32 pixel of image (h, w, C) at hint i + offset k, clipped to the image
 * (the adaptive pattern's few-hints path converts them to grey levels, then tap_weights).
 */
static PyObject *k_tap_pixels(PyObject *self, PyObject *args)
{
    PyObject *o_img, *o_hy, *o_hx, *o_out, *result = NULL;
    Py_ssize_t h, w, C;
    int patch;
    if (!PyArg_ParseTuple(args, "OnnnOOiO", &o_img, &h, &w, &C, &o_hy, &o_hx, &patch, &o_out))
        return NULL;
    if (patch < 1 || patch > 9 || (patch & 1) == 0 || h < 1 || w < 1 || C < 1) {
        PyErr_SetString(PyExc_ValueError, "_kernels.tap_pixels: odd patch size 1..9 and a non-empty image");
        return NULL;
    }
    Py_buffer bi, bhy, bhx, bo;
    const Py_ssize_t p2 = (Py_ssize_t)patch * patch, r = patch / 2;
    if (get_buf(o_img, &bi, 4, h * w * C, 0, "image") < 0)
        return NULL;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        goto r0;
    const Py_ssize_t n = bhy.len / 4;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto r1;
    if (get_buf(o_out, &bo, 4, p2 * n * C, 1, "out") < 0)
        goto r2;
    {
        const float *img = (const float *)bi.buf;
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        float *out = (float *)bo.buf;
        for (Py_ssize_t k = 0; k < p2; k++) {
            const Py_ssize_t dy = k / patch - r, dx = k % patch - r;
            for (Py_ssize_t i = 0; i < n; i++) {
                Py_ssize_t y = hy[i] + dy, x = hx[i] + dx;
                y = y < 0 ? 0 : y >= h ? h - 1 : y;
                x = x < 0 ? 0 : x >= w ? w - 1 : x;
                const float *src = img + (y * w + x) * C;
                float *dst = out + (k * n + i) * C;
                if (C == 3) {
                    dst[0] = src[0];
                    dst[1] = src[1];
                    dst[2] = src[2];
                } else {
                    for (Py_ssize_t c = 0; c < C; c++)
                        dst[c] = src[c];
                }
            }
        }
        result = Py_None;
        Py_INCREF(result);
    }
    PyBuffer_Release(&bo);
r2:
    PyBuffer_Release(&bhx);
r1:
    PyBuffer_Release(&bhy);
r0:
    PyBuffer_Release(&bi);
    return result;
}

/*
 * tap_weights(grey, hy, hx, table, patch, h, w, out): the adaptive weights from the grey
 * levels of the taps themselves, grey (P², n) uint8 offset-major (tap_pixels' order):
 * out[k, i] = table[k, |grey[k, i] - grey[centre, i]|] for taps inside the (h, w) image, 0
 * outside. The values of numpy's few-hints path in pattern.py.
 */
static PyObject *k_tap_weights(PyObject *self, PyObject *args)
{
    PyObject *o_grey, *o_hy, *o_hx, *o_table, *o_out, *result = NULL;
    Py_ssize_t h, w;
    int patch;
    if (!PyArg_ParseTuple(args, "OOOOinnO", &o_grey, &o_hy, &o_hx, &o_table, &patch, &h, &w, &o_out))
        return NULL;
    if (patch < 1 || patch > 9 || (patch & 1) == 0) {
        PyErr_SetString(PyExc_ValueError, "_kernels.tap_weights: odd patch size 1..9");
        return NULL;
    }
    Py_buffer bg, bhy, bhx, bt, bo;
    const Py_ssize_t p2 = (Py_ssize_t)patch * patch, r = patch / 2;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        return NULL;
    const Py_ssize_t n = bhy.len / 4;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto r0;
    if (get_buf(o_grey, &bg, 1, p2 * n, 0, "grey") < 0)
        goto r1;
    if (get_buf(o_table, &bt, 4, p2 * 257, 0, "table") < 0)
        goto r2;
    if (get_buf(o_out, &bo, 4, p2 * n, 1, "out") < 0)
        goto r3;
    {
        const unsigned char *grey = (const unsigned char *)bg.buf, *centre = grey + (p2 / 2) * n;
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        const float *table = (const float *)bt.buf;
        float *out = (float *)bo.buf;
        for (Py_ssize_t k = 0; k < p2; k++) {
            const Py_ssize_t dy = k / patch - r, dx = k % patch - r;
            const float *tk = table + k * 257;
            for (Py_ssize_t i = 0; i < n; i++) {
                const Py_ssize_t y = hy[i] + dy, x = hx[i] + dx;
                const int dg = (int)grey[k * n + i] - (int)centre[i], sign = dg >> 31;
                const int inside = y >= 0 && y < h && x >= 0 && x < w;
                out[k * n + i] = inside ? tk[(dg ^ sign) - sign] : 0.0f;
            }
        }
        result = Py_None;
        Py_INCREF(result);
    }
    PyBuffer_Release(&bo);
r3:
    PyBuffer_Release(&bt);
r2:
    PyBuffer_Release(&bg);
r1:
    PyBuffer_Release(&bhx);
r0:
    PyBuffer_Release(&bhy);
    return result;
}

/* ------------------------------------------------------------------ painted taps, padding */
/*
 * tap_positions(hy, hx, hd, whint, wk, patch, py, px, pd): the painted pixels of the winning
 * taps (whint[i], wk[i]): py = hy[whint] + dy[wk], px = hx[whint] + dx[wk] (int32, as numpy's
 * int32 sums), pd = hd[whint] (float64). Returns False, outputs partly written, when a hint or
 * offset is out of range (the caller then does it with numpy, whose indexing rules apply).
 */
struct positions_job {
    const int32_t *hy, *hx;
    const double *hd;
    const int64_t *wh, *wk;
    int32_t *py, *px;
    double *pd;
    Py_ssize_t n, m;
    int64_t p2;
    const uint32_t *tdy, *tdx;
    int bad;
};

static void positions_item(void *ctx, Py_ssize_t item)
{
    struct positions_job *job = (struct positions_job *)ctx;
    const Py_ssize_t a = item * ITEM, b = a + ITEM < job->m ? a + ITEM : job->m, n = job->n;
    const int32_t *hy = job->hy, *hx = job->hx;
    const double *hd = job->hd;
    const int64_t *wh = job->wh, *wk = job->wk;
    const uint32_t *tdy = job->tdy, *tdx = job->tdx;
    for (Py_ssize_t e = a; e < b; e++) {
        const int64_t i = wh[e], k = wk[e];
        if ((uint64_t)i >= (uint64_t)n || (uint64_t)k >= (uint64_t)job->p2) {
            SET_FLAG(&job->bad);
            return;
        }
        job->py[e] = (int32_t)((uint32_t)hy[i] + tdy[k]);  /* (int32 wrap-around, as numpy's int32 sums) */
        job->px[e] = (int32_t)((uint32_t)hx[i] + tdx[k]);
        job->pd[e] = hd[i];
    }
}

static PyObject *k_tap_positions(PyObject *self, PyObject *args)
{
    PyObject *o_hy, *o_hx, *o_hd, *o_wh, *o_wk, *o_py, *o_px, *o_pd, *result = NULL;
    int patch, threads;
    if (!PyArg_ParseTuple(args, "OOOOOiOOOi", &o_hy, &o_hx, &o_hd, &o_wh, &o_wk, &patch, &o_py, &o_px, &o_pd,
                          &threads))
        return NULL;
    if (patch < 1 || patch > 9 || (patch & 1) == 0) {
        PyErr_SetString(PyExc_ValueError, "_kernels.tap_positions: odd patch size 1..9");
        return NULL;
    }
    Py_buffer bhy, bhx, bhd, bwh, bwk, bpy, bpx, bpd;
    if (get_buf(o_hy, &bhy, 4, -1, 0, "hy") < 0)
        return NULL;
    const Py_ssize_t n = bhy.len / 4;
    if (get_buf(o_hx, &bhx, 4, n, 0, "hx") < 0)
        goto r0;
    if (get_buf(o_hd, &bhd, 8, n, 0, "hd") < 0)
        goto r1;
    if (get_buf(o_wh, &bwh, 8, -1, 0, "whint") < 0)
        goto r2;
    const Py_ssize_t m = bwh.len / 8;
    if (get_buf(o_wk, &bwk, 8, m, 0, "wk") < 0)
        goto r3;
    if (get_buf(o_py, &bpy, 4, m, 1, "py") < 0)
        goto r4;
    if (get_buf(o_px, &bpx, 4, m, 1, "px") < 0)
        goto r5;
    if (get_buf(o_pd, &bpd, 8, m, 1, "pd") < 0)
        goto r6;
    {
        const int32_t *hy = (const int32_t *)bhy.buf, *hx = (const int32_t *)bhx.buf;
        const double *hd = (const double *)bhd.buf;
        const int64_t *wh = (const int64_t *)bwh.buf, *wk = (const int64_t *)bwk.buf;
        int32_t *py = (int32_t *)bpy.buf, *px = (int32_t *)bpx.buf;
        double *pd = (double *)bpd.buf;
        const int64_t p2 = (int64_t)patch * patch, r = patch / 2;
        uint32_t tdy[81], tdx[81];  /* (no division per tap) */
        for (int64_t k = 0; k < p2; k++) {
            tdy[k] = (uint32_t)(k / patch - r);
            tdx[k] = (uint32_t)(k % patch - r);
        }
        struct positions_job job = {hy, hx, hd, wh, wk, py, px, pd, n, m, p2, tdy, tdx, 0};
        parallel_items(threads, (m + ITEM - 1) / ITEM, positions_item, &job);
        result = PyBool_FromLong(!job.bad);
    }
    PyBuffer_Release(&bpd);
r6:
    PyBuffer_Release(&bpx);
r5:
    PyBuffer_Release(&bpy);
r4:
    PyBuffer_Release(&bwk);
r3:
    PyBuffer_Release(&bwh);
r2:
    PyBuffer_Release(&bhd);
r1:
    PyBuffer_Release(&bhx);
r0:
    PyBuffer_Release(&bhy);
    return result;
}

/*
 * padding_extreme(px, pd, mode, shift): for pair_padding, in one pass over the painted
 * pixels (m >= 1): mode 0 max(pd - px), mode 1 max(rint(pd - px)), mode 2
 * min((px + shift) - pd), each term computed in float64 as numpy computes it.
 */
static PyObject *k_padding_extreme(PyObject *self, PyObject *args)
{
    PyObject *o_px, *o_pd, *result = NULL;
    int mode;
    long long shift;
    if (!PyArg_ParseTuple(args, "OOiL", &o_px, &o_pd, &mode, &shift))
        return NULL;
    Py_buffer bpx, bpd;
    if (get_buf(o_px, &bpx, 4, -1, 0, "px") < 0)
        return NULL;
    const Py_ssize_t m = bpx.len / 4;
    if (get_buf(o_pd, &bpd, 8, m, 0, "pd") < 0)
        goto r0;
    if (m < 1 || mode < 0 || mode > 2) {
        PyErr_SetString(PyExc_ValueError, "_kernels.padding_extreme: at least one pixel, mode 0, 1 or 2");
        goto r1;
    }
    {
        const int32_t *px = (const int32_t *)bpx.buf;
        const double *pd = (const double *)bpd.buf;
        double best;
        if (mode == 0) {
            best = pd[0] - (double)px[0];
            for (Py_ssize_t e = 1; e < m; e++) {
                const double v = pd[e] - (double)px[e];
                best = v > best ? v : best;
            }
        } else if (mode == 1) {
            best = rint(pd[0] - (double)px[0]);
            for (Py_ssize_t e = 1; e < m; e++) {
                const double v = rint(pd[e] - (double)px[e]);
                best = v > best ? v : best;
            }
        } else {
            best = (double)((int64_t)px[0] + shift) - pd[0];
            for (Py_ssize_t e = 1; e < m; e++) {
                const double v = (double)((int64_t)px[e] + shift) - pd[e];
                best = v < best ? v : best;
            }
        }
        result = PyFloat_FromDouble(best);
    }
r1:
    PyBuffer_Release(&bpd);
r0:
    PyBuffer_Release(&bpx);
    return result;
}

/* ------------------------------------------------------------------ pattern values */
/*
 * gather_values(draws, hint, k, n, per, channels, out): the random pattern's values of the
 * taps (hint[i], k[i]): out[i, c] = draws[row * channels + c] as float32, row = k[i] * n + hint[i]
 * (per > 1: a value per tap) or hint[i] (per == 1: one per patch). draws is uint8, at least
 * per * n * channels of it; hint and k int64; out (M, channels) float32. The same values as
 * numpy's take of the draws converted to float32 (every uint8 is exact in float32). Returns
 * False, out partly written, when a hint or offset is out of range (the caller then does it
 * with numpy, whose indexing rules apply), else True.
 */
struct gather_job {
    const unsigned char *draws;
    const int64_t *hint, *kk;
    float *out;
    Py_ssize_t n, per, channels, m;
    int bad;
};

static void gather_item(void *ctx, Py_ssize_t item)
{
    struct gather_job *job = (struct gather_job *)ctx;
    const Py_ssize_t a = item * ITEM, b = a + ITEM < job->m ? a + ITEM : job->m;
    const Py_ssize_t n = job->n, per = job->per, channels = job->channels;
    const int64_t *hint = job->hint, *kk = job->kk;
    float *out = job->out;
    for (Py_ssize_t i = a; i < b; i++) {
        const int64_t hi = hint[i], ki = per > 1 ? kk[i] : 0;
        if ((uint64_t)hi >= (uint64_t)n || (uint64_t)ki >= (uint64_t)per) {
            SET_FLAG(&job->bad);
            return;
        }
        const unsigned char *src = job->draws + (ki * n + hi) * channels;
        if (channels == 3) {
            out[3 * i] = (float)src[0];
            out[3 * i + 1] = (float)src[1];
            out[3 * i + 2] = (float)src[2];
        } else {
            for (Py_ssize_t c = 0; c < channels; c++)
                out[i * channels + c] = (float)src[c];
        }
    }
}

static PyObject *k_gather_values(PyObject *self, PyObject *args)
{
    PyObject *o_draws, *o_hint, *o_k, *o_out;
    Py_ssize_t n, per, channels;
    int threads;
    if (!PyArg_ParseTuple(args, "OOOnnnOi", &o_draws, &o_hint, &o_k, &n, &per, &channels, &o_out, &threads))
        return NULL;
    if (n < 0 || per < 1 || channels < 1) {
        PyErr_SetString(PyExc_ValueError, "_kernels.gather_values: n must be >= 0, per and channels >= 1");
        return NULL;
    }
    Py_buffer bd, bh, bk, bo;
    PyObject *result = NULL;
    if (get_buf(o_draws, &bd, 1, -1, 0, "draws") < 0)
        return NULL;
    if (get_buf(o_hint, &bh, 8, -1, 0, "hint") < 0)
        goto r0;
    const Py_ssize_t m = bh.len / 8;
    if (get_buf(o_k, &bk, 8, m, 0, "k") < 0)
        goto r1;
    if (get_buf(o_out, &bo, 4, m * channels, 1, "out") < 0)
        goto r2;
    if (bd.len / channels / per < n) {
        PyErr_SetString(PyExc_ValueError, "_kernels.gather_values: fewer draws than per * n * channels");
        goto r3;
    }
    {
        struct gather_job job = {(const unsigned char *)bd.buf, (const int64_t *)bh.buf, (const int64_t *)bk.buf,
                                 (float *)bo.buf, n, per, channels, m, 0};
        parallel_items(threads, (m + ITEM - 1) / ITEM, gather_item, &job);
        result = PyBool_FromLong(!job.bad);
    }
r3:
    PyBuffer_Release(&bo);
r2:
    PyBuffer_Release(&bk);
r1:
    PyBuffer_Release(&bh);
r0:
    PyBuffer_Release(&bd);
    return result;
}

/* ------------------------------------------------------------------ grey levels */
struct luminance_job {
    const float *src;
    void *dst;
    Py_ssize_t count;
    int rounded;
};

static void luminance_item(void *ctx, Py_ssize_t item)
{
    const struct luminance_job *job = (const struct luminance_job *)ctx;
    const Py_ssize_t a = item * ITEM, b = a + ITEM < job->count ? a + ITEM : job->count;
    const float *src = job->src;
    const float cr = 0.299f, cg = 0.587f, cb = 0.114f;
    if (job->rounded) {
        unsigned char *dst = (unsigned char *)job->dst;
        float grey[256];  /* a block of float grey levels, then clipped and rounded */
        for (Py_ssize_t i0 = a; i0 < b; i0 += 256) {
            const Py_ssize_t nb = b - i0 < 256 ? b - i0 : 256;
            const float *px = src + 3 * i0;
            for (Py_ssize_t i = 0; i < nb; i++) {
                const float g = px[3 * i] * cr + px[3 * i + 1] * cg;
                grey[i] = g + px[3 * i + 2] * cb;
            }
            Py_ssize_t i = 0;
#ifdef __SSE2__
            const __m128 zero = _mm_setzero_ps(), top = _mm_set1_ps(255.0f), magic = _mm_set1_ps(8388608.0f);
            for (; i + 16 <= nb; i += 16) {
                __m128i q[4];
                for (int l = 0; l < 4; l++) {
                    /* max(g, 0) is 0 for NaN (maxps returns its second operand when unordered) */
                    const __m128 g = _mm_min_ps(_mm_max_ps(_mm_loadu_ps(grey + i + 4 * l), zero), top);
                    q[l] = _mm_cvttps_epi32(_mm_sub_ps(_mm_add_ps(g, magic), magic));
                }
                const __m128i w = _mm_packus_epi16(_mm_packs_epi32(q[0], q[1]), _mm_packs_epi32(q[2], q[3]));
                _mm_storeu_si128((__m128i *)(dst + i0 + i), w);
            }
#endif
            for (; i < nb; i++) {
                float g = grey[i] > 0.0f ? grey[i] : 0.0f;  /* (NaN: 0) */
                g = g < 255.0f ? g : 255.0f;
                /* round half to even, exactly for 0 <= g <= 255 (two IEEE roundings, see round_even) */
                dst[i0 + i] = (unsigned char)(int32_t)((g + 8388608.0f) - 8388608.0f);
            }
        }
    } else {
        float *dst = (float *)job->dst;
        for (Py_ssize_t i = a; i < b; i++) {
            const float g = src[3 * i] * cr + src[3 * i + 1] * cg;
            dst[i] = g + src[3 * i + 2] * cb;
        }
    }
}

/*
 * luminance(rgb, out, rounded, threads): BT.601 grey of `count` RGB float32 pixels, per pixel
 * (r * 0.299f + g * 0.587f) + b * 0.114f in float32 (no fused multiply-add: pattern.py's numpy
 * formula, bit for bit); into float32 `out`, or with rounded = 1 into uint8 `out` as
 * rint(clip(grey, 0, 255)) (round half to even; NaN gives 0).
 */
static PyObject *k_luminance(PyObject *self, PyObject *args)
{
    PyObject *o_rgb, *o_out;
    int rounded, threads;
    if (!PyArg_ParseTuple(args, "OOii", &o_rgb, &o_out, &rounded, &threads))
        return NULL;
    Py_buffer brgb, bout;
    if (get_buf(o_rgb, &brgb, 4, -1, 0, "rgb") < 0)
        return NULL;
    const Py_ssize_t count = brgb.len / 12;
    if (brgb.len != count * 12 || get_buf(o_out, &bout, rounded ? 1 : 4, count, 1, "out") < 0) {
        if (brgb.len != count * 12)
            PyErr_SetString(PyExc_ValueError, "_kernels.luminance: rgb must hold whole RGB float32 pixels");
        PyBuffer_Release(&brgb);
        return NULL;
    }
    struct luminance_job job = {(const float *)brgb.buf, bout.buf, count, rounded};
    parallel_items(threads, (count + ITEM - 1) / ITEM, luminance_item, &job);
    PyBuffer_Release(&bout);
    PyBuffer_Release(&brgb);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"luminance", k_luminance, METH_VARARGS, "BT.601 grey levels of RGB float32 pixels (float32, or rounded to uint8)."},
    {"adaptive_weights", k_adaptive_weights, METH_VARARGS, "The adaptive pattern's tap weights from the grey rows."},
    {"tap_positions", k_tap_positions, METH_VARARGS, "The painted pixels (row, column, disparity) of the winning taps."},
    {"padding_extreme", k_padding_extreme, METH_VARARGS, "pair_padding's extreme column offset, in one pass."},
    {"tap_pixels", k_tap_pixels, METH_VARARGS, "The image pixels of every tap, clipped to the image."},
    {"tap_weights", k_tap_weights, METH_VARARGS, "The adaptive pattern's tap weights from the taps' grey levels."},
    {"gather_values", k_gather_values, METH_VARARGS, "The random pattern's values of the given taps, as float32."},
    {"winners", k_winners, METH_VARARGS, "Winning taps of the reference view, in the order (k, hint)."},
    {"render", k_render, METH_VARARGS, "The five planes of the pair (target view, occlusion, reference view) from the painted pixels."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "Compiled loops of vpp4dc.projection.projector (see _kernels.c).", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
