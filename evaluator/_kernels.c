/* Compiled inner loops of the evaluator: greedy NMS (PROTOCOL.md §4.1), nearest scene point
 * (§4.2), cup collision (§4.4), seal rim profiles (§4.5) and the official float32 wrench centre
 * (§4.6).
 *
 * Optional: when this extension is not built, evaluator.kernels falls back to the vectorised
 * numpy implementation of the same steps. Both are checked against each other and against the
 * golden cases in the tests.
 *
 * Arithmetic: IEEE float64 with the operation order of the numpy code, no implicit FMA contraction
 * (setup.py builds with -ffp-contract=off) and no -ffast-math. The explicit fused operations are
 * the rigid transforms: fma() in to_camera (float64, OpenBLAS's dgemm rounding) and fmaf() in
 * to_camera_f32 (float32, PROTOCOL §2.2), and the seal's local coordinates (fma(), PROTOCOL §4.5
 * step 2); all are exact on every CPU (in hardware or in libm).
 * On x86-64 the seal kernel is compiled for AVX2 + FMA, FMA alone and the baseline, chosen at run
 * time, and the float32 transform gets an FMA clone (same results; -DSUCTIONBOARD_NO_CLONES keeps
 * only the baseline, as the CI job without FMA, .ci/no-fma, does).
 *
 * Arguments: every function checks what it is given before it releases the GIL, and raises a
 * ValueError naming the argument otherwise: each array through the buffer protocol's format
 * (float64 'd', float32 'f', int64 'q'/'l', uint8 'B', native byte order), itemsize, ndim, shape
 * and C-contiguity (outputs also writable); lengths consistent with each other; and, in O(n),
 * every index array within [0, n) and every offset array starting at 0, non-decreasing and
 * ending at the length it covers. The loops then index only within the buffers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define NBINS 72

/* buffer element kinds (struct-module format codes) */
#define K_F64 'd'
#define K_F32 'f'
#define K_I64 'q'
#define K_U8 'B'

static const char *kind_name(char kind)
{
    switch (kind) {
    case K_F64: return "float64";
    case K_F32: return "float32";
    case K_I64: return "int64";
    default: return "uint8";
    }
}

/* Whether a buffer format string describes one native element of `kind`. */
static int format_is(const char *fmt, char kind)
{
    if (fmt == NULL)
        fmt = "B"; /* the buffer protocol's default: unsigned bytes */
    const int little = PY_LITTLE_ENDIAN;
    if (*fmt == '@' || *fmt == '=')
        fmt++;
    else if (*fmt == '<') {
        if (!little)
            return 0;
        fmt++;
    } else if (*fmt == '>' || *fmt == '!') {
        if (little)
            return 0;
        fmt++;
    }
    if (fmt[0] == '\0' || fmt[1] != '\0')
        return 0;
    if (kind == K_I64)
        return fmt[0] == 'q' || (fmt[0] == 'l' && sizeof(long) == 8);
    return fmt[0] == kind;
}

/* Get obj's buffer as a C-contiguous array of `kind` elements (writable when asked) with `ndim`
 * dimensions. shape[i] >= 0 is the required extent of dimension i, -1 any extent; on return
 * shape holds the buffer's extents. `from` (or NULL) names the argument that set shape[0] (for
 * the message). On failure: ValueError "name: ...", view->obj NULL. */
static int get_array(PyObject *obj, Py_buffer *view, const char *name, char kind, int writable, int ndim,
                     Py_ssize_t *shape, const char *from)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyObject *type, *value, *tb;
        PyErr_Fetch(&type, &value, &tb);
        PyErr_NormalizeException(&type, &value, &tb);
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous%s %s array (%S)", name,
                     writable ? " writable" : "", kind_name(kind), value ? value : Py_None);
        Py_XDECREF(type);
        Py_XDECREF(value);
        Py_XDECREF(tb);
        view->obj = NULL;
        return -1;
    }
    Py_ssize_t itemsize = kind == K_F64 || kind == K_I64 ? 8 : (kind == K_F32 ? 4 : 1);
    if (!format_is(view->format, kind) || view->itemsize != itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %s (format '%c', %zd bytes), got format '%s' of %zd bytes",
                     name, kind_name(kind), kind, itemsize, view->format ? view->format : "B", view->itemsize);
        goto fail;
    }
    if (!PyBuffer_IsContiguous(view, 'C')) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous array", name);
        goto fail;
    }
    if (view->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s: expected %d dimension(s), got %d", name, ndim, view->ndim);
        goto fail;
    }
    Py_ssize_t count = 1;
    for (int i = 0; i < ndim; i++) {
        Py_ssize_t got = view->shape ? view->shape[i] : view->len / itemsize;
        if (shape[i] >= 0 && got != shape[i]) {
            if (i == 0 && from)
                PyErr_Format(PyExc_ValueError, "%s: dimension 0 has length %zd, expected %zd (as %s)", name, got,
                             shape[0], from);
            else
                PyErr_Format(PyExc_ValueError, "%s: dimension %d has length %zd, expected %zd", name, i, got, shape[i]);
            goto fail;
        }
        shape[i] = got;
        count *= got;
    }
    if (count * itemsize != view->len) {
        PyErr_Format(PyExc_ValueError, "%s: buffer of %zd bytes does not match its shape", name, view->len);
        goto fail;
    }
    return 0;
fail:
    PyBuffer_Release(view);
    view->obj = NULL;
    return -1;
}

/* get_array for a 1-D array of n elements (n = -1: any; *got its length when not NULL). */
static int get_vec(PyObject *obj, Py_buffer *view, const char *name, char kind, int writable, Py_ssize_t n,
                   Py_ssize_t *got, const char *from)
{
    Py_ssize_t shape[1] = {n};
    if (get_array(obj, view, name, kind, writable, 1, shape, from) < 0)
        return -1;
    if (got)
        *got = shape[0];
    return 0;
}

/* get_array for an (n, m) array (n = -1: any; *got the number of rows when not NULL). */
static int get_mat(PyObject *obj, Py_buffer *view, const char *name, char kind, int writable, Py_ssize_t n,
                   Py_ssize_t m, Py_ssize_t *got, const char *from)
{
    Py_ssize_t shape[2] = {n, m};
    if (get_array(obj, view, name, kind, writable, 2, shape, from) < 0)
        return -1;
    if (got)
        *got = shape[0];
    return 0;
}

/* Every idx[i] (i < n) in [0, bound): O(n), before the GIL is released. */
static int check_indices(const int64_t *idx, Py_ssize_t n, Py_ssize_t bound, const char *name)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (idx[i] < 0 || idx[i] >= bound) {
            PyErr_Format(PyExc_ValueError, "%s: %s[%zd] = %lld is out of range [0, %zd)", name, name, i,
                         (long long)idx[i], bound);
            return -1;
        }
    return 0;
}

/* off (n+1,) a CSR offset array over the `length` items of the argument `of`: off[0] = 0,
 * non-decreasing, off[n] = length (O(n)). */
static int check_offsets(const int64_t *off, Py_ssize_t n, Py_ssize_t length, const char *name, const char *of)
{
    if (off[0] != 0) {
        PyErr_Format(PyExc_ValueError, "%s: %s[0] = %lld, expected 0", name, name, (long long)off[0]);
        return -1;
    }
    for (Py_ssize_t i = 1; i <= n; i++)
        if (off[i] < off[i - 1]) {
            PyErr_Format(PyExc_ValueError, "%s: not non-decreasing, %s[%zd] = %lld < %s[%zd] = %lld", name, name, i,
                         (long long)off[i], name, i - 1, (long long)off[i - 1]);
            return -1;
        }
    if (off[n] != length) {
        PyErr_Format(PyExc_ValueError, "%s: %s[%zd] = %lld, expected the number of points (as %s), %zd", name, name,
                     n, (long long)off[n], of, length);
        return -1;
    }
    return 0;
}

/* Every value finite (O(n)). */
static int check_finite(const double *v, Py_ssize_t n, const char *name)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(v[i])) {
            PyErr_Format(PyExc_ValueError, "%s: value %zd is not finite", name, i);
            return -1;
        }
    return 0;
}

static void release_all(Py_buffer **bufs, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (bufs[i]->obj)
            PyBuffer_Release(bufs[i]);
}

#if defined(__GNUC__)
#define ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define ALWAYS_INLINE inline
#endif

/* [x, y, z, 1] @ T.T for a row-major 4x4 T, rounded as OpenBLAS's dgemm kernels do it (the
 * official code and evaluator.geometry.transform_points go through numpy's matmul): one FMA
 * chain over the three coordinates, then the translation. fma() is exact on every CPU. The three
 * coordinates are written apart (the seal kernel's loops over them vectorise). */
static ALWAYS_INLINE void to_camera(const double *T, double x, double y, double z, double *ox, double *oy, double *oz)
{
    *ox = fma(z, T[2], fma(y, T[1], x * T[0])) + T[3];
    *oy = fma(z, T[6], fma(y, T[5], x * T[4])) + T[7];
    *oz = fma(z, T[10], fma(y, T[9], x * T[8])) + T[11];
}

/* The same product for a float32 cloud and a float32 pose (PROTOCOL §2.2): float32 throughout,
 * t0·x, then fmaf(t1, y, ·), fmaf(t2, z, ·), + t3, each rounded to float32 (the reference
 * machine's float32 matmul). Tf the pose's first three rows as float32 (pose_f32); x, y, z
 * float32 values held in doubles. fmaf() is exact on every CPU. */
static ALWAYS_INLINE void to_camera_f32(const float *Tf, double x, double y, double z, double *ox, double *oy,
                                        double *oz)
{
    float fx = (float)x, fy = (float)y, fz = (float)z;
    *ox = (double)(fmaf(Tf[2], fz, fmaf(Tf[1], fy, fx * Tf[0])) + Tf[3]);
    *oy = (double)(fmaf(Tf[6], fz, fmaf(Tf[5], fy, fx * Tf[4])) + Tf[7]);
    *oz = (double)(fmaf(Tf[10], fz, fmaf(Tf[9], fy, fx * Tf[8])) + Tf[11]);
}

/* A pose (4,4) float64 holding float32 values, as the float32 rows to_camera_f32 takes. */
static inline void pose_f32(const double *T, float *Tf)
{
    for (int i = 0; i < 12; i++)
        Tf[i] = (float)T[i];
}

/* The rim bin of an angle, exactly as evaluator.seal.bin_of (−1 on an edge). */
static inline int bin_of(double theta, const double *edges)
{
    double est = floor((theta + M_PI) * ((double)NBINS / (2 * M_PI)));
    int b;
    if (!(est >= 0)) /* also NaN */
        b = 0;
    else if (est > NBINS - 1)
        b = NBINS - 1;
    else
        b = (int)est;
    if (theta <= edges[b])
        b = b - 1 < 0 ? 0 : b - 1;
    if (theta >= edges[b + 1])
        b = b + 1 > NBINS - 1 ? NBINS - 1 : b + 1;
    return (theta > edges[b] && theta < edges[b + 1]) ? b : -1;
}

/* an angle this close to a bin edge is decided with the exact atan2 (in units of tan: the angle is
 * then at least ATAN_GUARD / 2 rad from the edge) */
#define ATAN_GUARD 1e-6
/* points of a cell handled per batch in the seal kernel */
#define CHUNK 128

/* tan(5°·k), k = 0…9 (tan 0 = 0 and tan 45° = 1 exactly): the bin edges within one octant (the 72
 * bins are 5° wide and every octant boundary is a bin edge). Filled at module init. */
static double TAN5[10];

/* The rim bin of the point (lx, ly) without atan2, when the point's angle lies clearly inside a
 * bin; -2 otherwise (then the caller uses the exact atan2 and bin_of). The octant comes from the
 * signs and from which of |lx|, |ly| is larger; within it, a = min/max = tan of the angle to the
 * nearest axis is compared with the bin edges' tangents. When a lies farther than ATAN_GUARD from
 * every one of them, the exact angle lies in the same bin. Branch-free: 0/0, inf/inf and NaN give
 * a NaN a, which fails the guard; a = 0 (a point on an axis) and a = 1 (a diagonal) fail it too. */
static ALWAYS_INLINE int fast_bin(double lx, double ly)
{
    double ax = fabs(lx), ay = fabs(ly);
    double mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
    double a = mn / mx;
    const double *t = TAN5, g = ATAN_GUARD;
    int k = (a > t[1]) + (a > t[2]) + (a > t[3]) + (a > t[4]) + (a > t[5]) + (a > t[6]) + (a > t[7]) + (a > t[8]);
    int clear = (fabs(a - t[0]) > g) & (fabs(a - t[1]) > g) & (fabs(a - t[2]) > g) & (fabs(a - t[3]) > g) &
                (fabs(a - t[4]) > g) & (fabs(a - t[5]) > g) & (fabs(a - t[6]) > g) & (fabs(a - t[7]) > g) &
                (fabs(a - t[8]) > g) & (fabs(a - t[9]) > g);
    int idx = ay > ax ? 17 - k : k; /* 5° steps from +x in the first quadrant */
    idx = lx < 0 ? 35 - idx : idx;  /* upper half plane */
    int b = ly < 0 ? 35 - idx : 36 + idx;
    return clear ? b : -2;
}

/* Position of the lowest set bit of a non-zero word. */
static inline int lowest_bit(uint64_t w)
{
#if defined(__GNUC__)
    return __builtin_ctzll(w);
#else
    int k = 0;
    while (!(w & 1)) {
        w >>= 1;
        k++;
    }
    return k;
#endif
}

/* A cell of one slice near a suction's line: its points' range and its centre relative to the
 * suction point (object frame), with the centre's coordinate along the line. */
struct near_cell {
    int64_t j0, j1;
    double V0, V1, V2, va;
};

/* Prefetch (into L2) the coordinates of points [j0, j1) of a near cell when it is listed (see
 * seal_one_body), eight doubles (a cache line) at a time. */
static ALWAYS_INLINE void prefetch_points(const double *X, const double *Y, const double *Z, int64_t j0, int64_t j1)
{
#if defined(__GNUC__)
    for (int64_t j = j0; j < j1; j += 8) {
        __builtin_prefetch(X + j, 0, 2);
        __builtin_prefetch(Y + j, 0, 2);
        __builtin_prefetch(Z + j, 0, 2);
    }
#else
    (void)X, (void)Y, (void)Z, (void)j0, (void)j1;
#endif
}

struct seal_grid {
    const double *X, *Y, *Z; /* object-frame points, cell by cell */
    const int64_t *off;      /* CSR over the regular grid */
    const double *lo;        /* grid origin (3,) */
    const int64_t *dims;     /* grid shape (3,) */
    int64_t strides[3];
    double cell, half_diag, r_vox, r_vox2;
    const double *T;     /* object -> camera (4,4) */
    const double *edges; /* bin edges (73,) */
    double rho, rho2, ring_min, ring_min2, above, margin, z_off, inside_h, radius, ring_in, ring_out;
    int float32; /* float32 cloud and pose: to_camera_f32 */
};

/* Coefficients of atan(a) ≈ a·P(a²) on [0, 1] (fitted here; max error 3.8e-8 rad). */
static const double ATAN_C[8] = {0.9999993359849498, -0.3332986254815738, 0.19946587270218036,
                                 -0.13908744376125273, 0.09642506284274417, -0.05591673251349645,
                                 0.021866130621257866, -0.004055474856126189};

/* atan2(y, x) within 4e-8 rad (the polynomial's error plus rounding); for bounds only. */
static ALWAYS_INLINE double angle_approx(double y, double x)
{
    double ax = fabs(x), ay = fabs(y);
    double mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
    double a = mx > 0 ? mn / mx : 0, s = a * a;
    double t = ATAN_C[7];
    for (int i = 6; i >= 0; i--)
        t = t * s + ATAN_C[i];
    t *= a;
    t = ay > ax ? M_PI / 2 - t : t;
    t = x < 0 ? M_PI - t : t;
    return y < 0 ? -t : t;
}

/* The lowest rim height among the bins a cell's points can fall in: the cell's centre projects to
 * (cx, cy) in the seal frame's plane and its points lie within `reach` of the centre, so their angles
 * lie within asin(reach / |(cx, cy)|) of the centre's (both angles from angle_approx, the range
 * 1e-6 + 1e-7 rad wider on each side, far above their error; the frame's own rounding is in
 * `reach`), or anywhere
 * when the cell reaches the axis. -inf while one of those bins is empty. A point whose height cannot
 * exceed this cannot raise its bin (the test is strict). */
static ALWAYS_INLINE double cell_floor(const double *h, double cx, double cy, double reach)
{
    double rc = sqrt(cx * cx + cy * cy), low = INFINITY;
    long b0 = 0, n = NBINS;
    if (rc > reach) {
        /* asin(x) = atan2(x, sqrt(1 - x²)); both angles from angle_approx (1e-7 wider still) */
        double x = reach / rc;
        double theta = angle_approx(cy, cx), half = angle_approx(x, sqrt(1 - x * x));
        const double k = (double)NBINS / (2 * M_PI), slack = 1e-6 + 1e-7;
        long c0 = (long)floor((theta - half - slack + M_PI) * k), c1 = (long)floor((theta + half + slack + M_PI) * k);
        if (c1 - c0 + 1 < NBINS) {
            b0 = ((c0 % NBINS) + NBINS) % NBINS;
            n = c1 - c0 + 1;
        }
    }
    for (long i = 0, b = b0; i < n; i++, b = b + 1 == NBINS ? 0 : b + 1)
        low = h[b] < low ? h[b] : low;
    return low;
}

/* One suction's rim profile: h (72,) raised in place; returns 1 when the seal failed. p/u the
 * line in the object frame (u unit), pc/F the suction point and seal frame in the camera frame.
 * Compiled three times (seal_one_for_cpu picks one): for AVX2 + FMA CPUs the pre-selection and
 * bin loops are vectorised 4-wide and the explicit fma() calls are single instructions; the
 * results are the same bits in every variant. */
static ALWAYS_INLINE int seal_one_body(const struct seal_grid *g, const double *p, const double *u,
                                       const double *pc, const double *F, double *h, struct near_cell *near,
                                       int64_t n_near_max)
{
    const double *X = g->X, *Y = g->Y, *Z = g->Z, *lo = g->lo, *T = g->T;
    const int64_t *off = g->off, *dims = g->dims;
    const double cell = g->cell, half_diag = g->half_diag, r_vox2 = g->r_vox2;
    const double rho = g->rho, rho2 = g->rho2, ring_min = g->ring_min, ring_min2 = g->ring_min2;
    const double above = g->above, margin = g->margin, z_off = g->z_off, inside_h = g->inside_h;
    const double radius = g->radius, ring_in = g->ring_in, ring_out = g->ring_out;
    const double u0 = u[0], u1 = u[1], u2 = u[2], p0 = p[0], p1 = p[1], p2 = p[2];
    const double pc0 = pc[0], pc1 = pc[1], pc2 = pc[2];
    const double F0 = F[0], F1 = F[1], F2 = F[2], F3 = F[3], F4 = F[4], F5 = F[5], F6 = F[6], F7 = F[7], F8 = F[8];
    float Tf[12]; /* the pose as float32 (its values are float32 when g->float32) */
    pose_f32(T, Tf);
    int filled = 0;
    for (int b = 0; b < NBINS; b++)
        filled += h[b] > -INFINITY;
    /* dominant axis a of u, the other two bx, cx */
    int a = 0;
    for (int i = 1; i < 3; i++)
        if (fabs(u[i]) > fabs(u[a]))
            a = i;
    int bx = (a + 1) % 3, cx = (a + 2) % 3;
    double ua = u[a];
    double R = g->r_vox / fabs(ua) + 1e-9; /* in-plane reach of the cylinder in a slice */
    int64_t n_a = dims[a];
    /* the seal frame's x and y axes in the object frame (lx = (q_cam - p_cam)·Fx = (q_obj - p_obj)·(Rᵀ Fx)),
     * to bound the rim bins a cell's points can fall in (cell_floor) */
    double fx[3], fy[3];
    for (int i = 0; i < 3; i++) {
        fx[i] = T[i] * F[0] + T[4 + i] * F[3] + T[8 + i] * F[6];
        fy[i] = T[i] * F[1] + T[4 + i] * F[4] + T[8 + i] * F[7];
    }
    /* a cell's points lie within this distance of its centre, frame rounding included */
    const double reach = half_diag * 1.01 + 2 * margin;
    for (int64_t step = 0; step < n_a; step++) {
        int64_t s = ua > 0 ? n_a - 1 - step : step; /* highest t first */
        double ac = lo[a] + (s + 0.5) * cell;
        double ts = (ac - p[a]) / ua;
        double Lb = p[bx] + ts * u[bx], Lc = p[cx] + ts * u[cx];
        double fb0 = ceil((Lb - R - lo[bx]) / cell - 0.5), fb1 = floor((Lb + R - lo[bx]) / cell - 0.5);
        double fc0 = ceil((Lc - R - lo[cx]) / cell - 0.5), fc1 = floor((Lc + R - lo[cx]) / cell - 0.5);
        /* clip to the grid before any conversion to integers (far lines give huge values) */
        fb0 = fb0 > 0 ? fb0 : 0;
        fc0 = fc0 > 0 ? fc0 : 0;
        fb1 = fb1 < (double)(dims[bx] - 1) ? fb1 : (double)(dims[bx] - 1);
        fc1 = fc1 < (double)(dims[cx] - 1) ? fc1 : (double)(dims[cx] - 1);
        if (!(fb0 <= fb1 && fc0 <= fc1))
            continue;
        if ((fb1 - fb0 + 1) * (fc1 - fc0 + 1) > (double)n_near_max)
            return 2; /* cannot happen: seal_profiles sizes `near` for the widest window */
        /* the slice's cells near the line are listed first (their points prefetched), then
         * scanned in the same order */
        int n_near = 0;
        for (int64_t ib = (int64_t)fb0; ib <= (int64_t)fb1; ib++) {
            for (int64_t ic = (int64_t)fc0; ic <= (int64_t)fc1; ic++) {
                int64_t idx3[3];
                idx3[a] = s;
                idx3[bx] = ib;
                idx3[cx] = ic;
                double V0 = lo[0] + (idx3[0] + 0.5) * cell - p0;
                double V1 = lo[1] + (idx3[1] + 0.5) * cell - p1;
                double V2 = lo[2] + (idx3[2] + 0.5) * cell - p2;
                double va = V0 * u0 + V1 * u1 + V2 * u2;
                double vd2 = V0 * V0 + V1 * V1 + V2 * V2 - va * va;
                if (vd2 > r_vox2)
                    continue;
                /* the whole cell well inside the ring and low: nothing in it can matter */
                if (va + half_diag <= above && sqrt(vd2 > 0 ? vd2 : 0) + half_diag < ring_min)
                    continue;
                int64_t lin = idx3[0] * g->strides[0] + idx3[1] * g->strides[1] + idx3[2];
                int64_t j0 = off[lin], j1 = off[lin + 1];
                if (j0 == j1)
                    continue;
                near[n_near++] = (struct near_cell){j0, j1, V0, V1, V2, va};
                prefetch_points(X, Y, Z, j0, j1);
            }
        }
        for (int k = 0; k < n_near; k++) {
            {
                const struct near_cell *nc = near + k;
                const int64_t j0 = nc->j0, j1 = nc->j1;
                const double V0 = nc->V0, V1 = nc->V1, V2 = nc->V2, va = nc->va;
                /* ring points at or below `thr` along the line cannot raise the bins they can fall in
                 * (their camera-frame height is at most along + margin): typically the far side of
                 * the object behind a complete front rim, and the low side of a tilted one */
                double thr = -INFINITY;
                if (filled > 0) { /* else every cell_floor is -inf */
                    double floor_h = cell_floor(h, V0 * fx[0] + V1 * fx[1] + V2 * fx[2],
                                                V0 * fy[0] + V1 * fy[1] + V2 * fy[2], reach);
                    thr = floor_h + z_off - margin - 1e-9;
                    if (va + half_diag <= above && va + half_diag <= thr)
                        continue; /* the whole cell: nothing in it can matter */
                }
                /* in chunks, three branch-free passes (so that independent points overlap in the
                 * pipeline) and one pass of decisions */
                for (int64_t c0 = j0; c0 < j1; c0 += CHUNK) {
                    int64_t c1 = c0 + CHUNK < j1 ? c0 + CHUNK : j1;
                    int n = 0;
                    /* object-frame pre-selection: a flag per point (a loop the compiler vectorises),
                     * then the flagged points' positions, eight flags at a time as a bit mask */
                    int cn = (int)(c1 - c0);
                    uint8_t flag[CHUNK] __attribute__((aligned(8)));
                    const double *Xc = X + c0, *Yc = Y + c0, *Zc = Z + c0;
                    for (int i = 0; i < cn; i++) {
                        double qx = Xc[i] - p0, qy = Yc[i] - p1, qz = Zc[i] - p2;
                        double along = qx * u0 + qy * u1 + qz * u2;
                        double d2 = qx * qx + qy * qy + qz * qz - along * along;
                        flag[i] = (d2 < rho2) & (((d2 > ring_min2) & (along > thr)) | (along > above));
                    }
                    for (int i = cn; i < ((cn + 7) & ~7); i++)
                        flag[i] = 0;
                    double SX[CHUNK], SY[CHUNK], SZ[CHUNK]; /* the flagged points, packed */
                    for (int i0 = 0; i0 < cn; i0 += 8) {
#if PY_LITTLE_ENDIAN
                        uint64_t w;
                        memcpy(&w, flag + i0, 8);
                        /* flag bytes 0/1 -> bit k = flag k: the product moves bit 8k (byte k) to bit
                         * 56 + k, without collisions or carries */
                        uint64_t bits = (w * 0x0102040810204080ULL) >> 56;
#else
                        uint64_t bits = 0;
                        for (int k = 0; k < 8; k++)
                            bits |= (uint64_t)flag[i0 + k] << k;
#endif
                        while (bits) {
                            int i = i0 + lowest_bit(bits);
                            SX[n] = Xc[i];
                            SY[n] = Yc[i];
                            SZ[n] = Zc[i];
                            n++;
                            bits &= bits - 1;
                        }
                    }
                    /* exact: [q, 1] @ T.T, then (q_cam - p) @ F (loops the compiler vectorises) */
                    double QX[CHUNK], QY[CHUNK], QZ[CHUNK];
                    if (g->float32)
                        for (int i = 0; i < n; i++)
                            to_camera_f32(Tf, SX[i], SY[i], SZ[i], QX + i, QY + i, QZ + i);
                    else
                        for (int i = 0; i < n; i++)
                            to_camera(T, SX[i], SY[i], SZ[i], QX + i, QY + i, QZ + i);
                    double LX[CHUNK], LY[CHUNK], LZ[CHUNK], RR[CHUNK];
                    for (int i = 0; i < n; i++) {
                        double rx = QX[i] - pc0, ry = QY[i] - pc1, rz = QZ[i] - pc2;
                        /* PROTOCOL §4.5 step 2: l_c = fma(r_z, F[2,c], fma(r_y, F[1,c], r_x·F[0,c])) */
                        double lx = fma(rz, F6, fma(ry, F3, rx * F0));
                        double ly = fma(rz, F7, fma(ry, F4, rx * F1));
                        LX[i] = lx;
                        LY[i] = ly;
                        LZ[i] = fma(rz, F8, fma(ry, F5, rx * F2));
                        RR[i] = sqrt(lx * lx + ly * ly);
                    }
                    int BIN[CHUNK];
                    for (int i = 0; i < n; i++)
                        BIN[i] = fast_bin(LX[i], LY[i]);
                    for (int i = 0; i < n; i++) {
                        double r = RR[i], lz = LZ[i];
                        if (lz > inside_h && r < radius)
                            return 1;
                        if (r > ring_in && r < ring_out) {
                            int bin = BIN[i];
                            if (bin == -2)
                                bin = bin_of(atan2(LY[i], LX[i]), g->edges);
                            double hz = lz - z_off;
                            if (bin >= 0 && hz > h[bin]) {
                                if (h[bin] == -INFINITY)
                                    filled++;
                                h[bin] = hz;
                            }
                        }
                    }
                }
            }
        }
        /* can the remaining slices still matter? (bound on t of their points within rho) */
        if (step + 1 < n_a && filled == NBINS) {
            double t_rem = ua > 0 ? (lo[a] + s * cell - p[a] + rho) / ua : (lo[a] + (s + 1) * cell - p[a] - rho) / ua;
            if (t_rem + margin < above) {
                double hmin = h[0];
                for (int b = 1; b < NBINS; b++)
                    hmin = h[b] < hmin ? h[b] : hmin;
                if (hmin + z_off - margin > t_rem)
                    break;
            }
        }
    }
    return 0;
}

#define SEAL_ONE_ARGS const struct seal_grid *g, const double *p, const double *u, const double *pc, \
    const double *F, double *h, struct near_cell *near, int64_t n_near_max
typedef int (*seal_one_fn)(SEAL_ONE_ARGS);
static int seal_one_default(SEAL_ONE_ARGS) { return seal_one_body(g, p, u, pc, F, h, near, n_near_max); }
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && !defined(SUCTIONBOARD_NO_CLONES)
#define SEAL_ONE_VARIANTS 1
/* the same body compiled for AVX2 + FMA and for FMA alone, chosen at run time by the CPU's
 * features (target_clones would dispatch "arch=haswell" on the CPU model instead) */
__attribute__((target("avx2,fma"))) static int seal_one_avx2(SEAL_ONE_ARGS)
{
    return seal_one_body(g, p, u, pc, F, h, near, n_near_max);
}
__attribute__((target("fma"))) static int seal_one_fma(SEAL_ONE_ARGS)
{
    return seal_one_body(g, p, u, pc, F, h, near, n_near_max);
}
#endif
#undef SEAL_ONE_ARGS

/* The variant of seal_one for this CPU: the widest it supports, or at most the one named by
 * $SUCTIONBOARD_KERNEL_ISA ("default", "fma", "avx2"; for the tests that compare them). */
static seal_one_fn seal_one_for_cpu(void)
{
#ifdef SEAL_ONE_VARIANTS
    const char *want = getenv("SUCTIONBOARD_KERNEL_ISA");
    int cap = want == NULL ? 2 : strcmp(want, "default") == 0 ? 0 : strcmp(want, "fma") == 0 ? 1 : 2;
    __builtin_cpu_init();
    if (cap >= 2 && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
        return seal_one_avx2;
    if (cap >= 1 && __builtin_cpu_supports("fma"))
        return seal_one_fma;
#endif
    return seal_one_default;
}

/* seal_profiles(xyz, offsets, lo, cell, dims, T, p_cam, F, p_obj, u_obj, edges, line_params,
 *               params, heights, failed)
 *
 * One object, K suctions (of any views). xyz (3,M) object-frame points stored cell by cell;
 * offsets (ncell+1,) int64 CSR over the regular grid (origin lo (3,), cubic cells of `cell` m,
 * dims (3,) int64, linear cell id (ix*ny + iy)*nz + iz). T (K,4,4) each suction's object -> camera
 * pose. p_cam (K,3), F (K,3,3) seal frames (columns x, y, z; camera frame); p_obj (K,3), u_obj
 * (K,3) the same lines in the object frame (u unit). line_params (K,4) = each suction's (rho,
 * ring_min, above, margin), finite; params = (z_offset, inside_height, radius, ring_inner,
 * ring_outer, float32) — float32 ≠ 0: the cloud and T hold float32 values and the product is
 * float32 (to_camera_f32). heights (K,72) in/out (max of ring z - z_offset per bin), failed (K,)
 * uint8 out.
 *
 * Cells are visited slice by slice along the line's dominant axis, from the far end of the
 * approach direction (highest t) backwards; a suction stops early once it failed, or once every
 * bin holds a height that no point of the remaining slices can reach and no remaining point can
 * lie high inside the cup. Every point within rho of the line that could still raise a bin or fail
 * the seal is tested exactly in the camera frame (the object-frame distance and height only
 * pre-select, with the margins built into rho/ring_min/above/margin): a ring point is skipped when
 * it lies no higher than the lowest height among the bins its cell can reach (cell_floor), which
 * typically settles the far side of the object once the front rim is complete.
 */
static PyObject *seal_profiles(PyObject *self, PyObject *args)
{
    PyObject *o_xyz, *o_off, *o_lo, *o_dims, *o_T, *o_pc, *o_F, *o_po, *o_uo, *o_edges, *o_lp, *o_par, *o_h, *o_fail;
    double cell;
    if (!PyArg_ParseTuple(args, "OOOdOOOOOOOOOOO", &o_xyz, &o_off, &o_lo, &cell, &o_dims, &o_T, &o_pc, &o_F,
                          &o_po, &o_uo, &o_edges, &o_lp, &o_par, &o_h, &o_fail))
        return NULL;
    Py_buffer b_xyz = {0}, b_off = {0}, b_lo = {0}, b_dims = {0}, b_T = {0}, b_pc = {0}, b_F = {0}, b_po = {0},
              b_uo = {0}, b_edges = {0}, b_lp = {0}, b_par = {0}, b_h = {0}, b_fail = {0};
    Py_buffer *all[] = {&b_xyz, &b_off, &b_lo, &b_dims, &b_T, &b_pc, &b_F, &b_po, &b_uo, &b_edges, &b_lp, &b_par, &b_h, &b_fail};
    PyObject *ret = NULL;
    Py_ssize_t K, M, ncell = 1;
    Py_ssize_t s_xyz[2] = {3, -1}, s_F[3] = {-1, 3, 3}, s_T[3] = {-1, 4, 4};
    if (get_vec(o_fail, &b_fail, "failed", K_U8, 1, -1, &K, NULL) < 0 || get_vec(o_dims, &b_dims, "dims", K_I64, 0, 3, NULL, NULL) < 0 ||
        get_array(o_xyz, &b_xyz, "xyz", K_F64, 0, 2, s_xyz, NULL) < 0)
        goto done;
    M = s_xyz[1];
    const int64_t *dims = (const int64_t *)b_dims.buf;
    for (int i = 0; i < 3; i++) {
        if (dims[i] < 0 || (dims[i] > 0 && ncell > (PY_SSIZE_T_MAX / 8 - 1) / dims[i])) {
            PyErr_Format(PyExc_ValueError, "dims: dims[%d] = %lld, expected a non-negative grid shape of at most 2^60 cells", i,
                         (long long)dims[i]);
            goto done;
        }
        ncell *= (Py_ssize_t)dims[i];
    }
    if (!(isfinite(cell) && cell > 0)) {
        PyErr_Format(PyExc_ValueError, "cell: expected a positive finite edge (m), got %R", PyTuple_GET_ITEM(args, 3));
        goto done;
    }
    s_F[0] = K;
    s_T[0] = K;
    if (get_vec(o_off, &b_off, "offsets", K_I64, 0, ncell + 1, NULL, "dims") < 0 || get_vec(o_lo, &b_lo, "lo", K_F64, 0, 3, NULL, NULL) < 0 ||
        get_array(o_T, &b_T, "T", K_F64, 0, 3, s_T, "failed") < 0 || get_mat(o_pc, &b_pc, "p_cam", K_F64, 0, K, 3, NULL, "failed") < 0 ||
        get_array(o_F, &b_F, "F", K_F64, 0, 3, s_F, "failed") < 0 || get_mat(o_po, &b_po, "p_obj", K_F64, 0, K, 3, NULL, "failed") < 0 ||
        get_mat(o_uo, &b_uo, "u_obj", K_F64, 0, K, 3, NULL, "failed") < 0 ||
        get_vec(o_edges, &b_edges, "edges", K_F64, 0, NBINS + 1, NULL, NULL) < 0 ||
        get_mat(o_lp, &b_lp, "line_params", K_F64, 0, K, 4, NULL, "failed") < 0 ||
        get_vec(o_par, &b_par, "params", K_F64, 0, 6, NULL, NULL) < 0 ||
        get_mat(o_h, &b_h, "heights", K_F64, 1, K, NBINS, NULL, "failed") < 0)
        goto done;
    if (check_offsets((const int64_t *)b_off.buf, ncell, M, "offsets", "xyz") < 0 ||
        check_finite((const double *)b_lp.buf, 4 * K, "line_params") < 0)
        goto done;

    const double *par = (const double *)b_par.buf;
    struct seal_grid g;
    g.X = (const double *)b_xyz.buf;
    g.Y = g.X + M;
    g.Z = g.X + 2 * M;
    g.off = (const int64_t *)b_off.buf;
    g.lo = (const double *)b_lo.buf;
    g.dims = dims;
    g.strides[0] = dims[1] * dims[2];
    g.strides[1] = dims[2];
    g.strides[2] = 1;
    g.cell = cell;
    g.half_diag = cell * sqrt(3.0) / 2;
    g.edges = (const double *)b_edges.buf;
    g.z_off = par[0];
    g.inside_h = par[1];
    g.radius = par[2];
    g.ring_in = par[3];
    g.ring_out = par[4];
    g.float32 = par[5] != 0;
    const double *TT = (const double *)b_T.buf, *LP = (const double *)b_lp.buf;
    const double *PC = (const double *)b_pc.buf, *FF = (const double *)b_F.buf;
    const double *PO = (const double *)b_po.buf, *UO = (const double *)b_uo.buf;
    double *H = (double *)b_h.buf;
    uint8_t *failed = (uint8_t *)b_fail.buf;

    /* room for the near cells of one slice: a slice's window is at most 2R/cell + 2 cells wide
     * along each of its axes (R = r_vox / |u_a| as in seal_one, |u_a| the largest component), and
     * at most the grid's extent */
    double w = 0;
    int overflow = 0;
    for (Py_ssize_t k = 0; k < K; k++) {
        const double *u = UO + 3 * k;
        double ua = fmax(fabs(u[0]), fmax(fabs(u[1]), fabs(u[2])));
        double r_vox = LP[4 * k] + g.half_diag + 1e-9; /* as set for the suction below */
        double wk = 2 * (r_vox / ua + 1e-9) / cell + 2; /* +inf for ua = 0; NaN rows are skipped */
        w = wk > w ? wk : w;
    }
    Py_ssize_t plane = dims[0] * dims[1];
    plane = dims[0] * dims[2] > plane ? dims[0] * dims[2] : plane;
    plane = dims[1] * dims[2] > plane ? dims[1] * dims[2] : plane;
    Py_ssize_t n_near = w * w < (double)plane ? (Py_ssize_t)(w * w) + 1 : plane;
    struct near_cell *near = PyMem_Malloc((size_t)(n_near > 0 ? n_near : 1) * sizeof(struct near_cell));
    if (near == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    seal_one_fn seal_one = seal_one_for_cpu();
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < K; k++) {
        failed[k] = 0;
        const double *p = PO + 3 * k, *u = UO + 3 * k, *pc = PC + 3 * k, *F = FF + 9 * k;
        int finite = 1;
        for (int i = 0; i < 3; i++)
            finite &= isfinite(p[i]) && isfinite(u[i]) && isfinite(pc[i]);
        for (int i = 0; i < 9; i++)
            finite &= isfinite(F[i]);
        if (!finite)
            continue; /* NaN frame or direction: seal 0 (decided by the caller) */
        /* this suction's pose and pre-selection radii (with their margin) */
        const double *lp = LP + 4 * k;
        g.T = TT + 16 * k;
        g.rho = lp[0];
        g.ring_min = lp[1];
        g.above = lp[2];
        g.margin = lp[3];
        g.r_vox = g.rho + g.half_diag + 1e-9;
        g.r_vox2 = g.r_vox * g.r_vox;
        g.rho2 = g.rho * g.rho;
        g.ring_min2 = g.ring_min * g.ring_min;
        int r = seal_one(&g, p, u, pc, F, H + NBINS * k, near, n_near);
        overflow |= r == 2;
        failed[k] = (uint8_t)(r == 1);
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(near);
    if (overflow) {
        PyErr_SetString(PyExc_RuntimeError, "seal_profiles: a slice's window exceeded its buffer (a bug)");
        goto done;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}


/* numpy's pairwise summation of n float32 values (loops_utils.h: 8 accumulators, blocks of 128,
 * halves rounded down to a multiple of 8), float32 throughout. */
static float pairwise_sum_f32(const float *a, Py_ssize_t n)
{
    if (n < 8) {
        float res = 0.f;
        for (Py_ssize_t i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    if (n <= 128) {
        float r[8];
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        Py_ssize_t i;
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        float res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    }
    Py_ssize_t n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum_f32(a, n2) + pairwise_sum_f32(a + n2, n - n2);
}

/* Transform a block of float32 points (to_camera_f32) into three column buffers. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && !defined(SUCTIONBOARD_NO_CLONES)
__attribute__((target_clones("fma", "default")))
#endif
static void transform_block_f32(const float *xyz, Py_ssize_t n, const double *T, float *cx, float *cy, float *cz)
{
    float Tf[12];
    pose_f32(T, Tf);
    for (Py_ssize_t j = 0; j < n; j++) {
        double qx, qy, qz;
        to_camera_f32(Tf, xyz[3 * j], xyz[3 * j + 1], xyz[3 * j + 2], &qx, &qy, &qz);
        cx[j] = (float)qx;
        cy[j] = (float)qy;
        cz[j] = (float)qz;
    }
}

/* center_f32(xyz, T, block, out)
 *
 * The official wrench centre of a float32 cloud (PROTOCOL §4.6): xyz (M,3) float32 as stored
 * (object frame, stored order), T (4,4) float64 holding float32 values (object -> camera). Each
 * point is transformed as the float32 product (to_camera_f32); each coordinate column is summed
 * the way numpy 1.23 reduces a column (pairwise within blocks of `block` values, the block sums
 * added in order to a float32 accumulator starting at 0) and divided by M in float32.
 * out (3,) float64 receives the three float32 means.
 */
static PyObject *center_f32(PyObject *self, PyObject *args)
{
    PyObject *o_xyz, *o_T, *o_out;
    Py_ssize_t block;
    if (!PyArg_ParseTuple(args, "OOnO", &o_xyz, &o_T, &block, &o_out))
        return NULL;
    Py_buffer b_xyz = {0}, b_T = {0}, b_out = {0};
    Py_buffer *all[] = {&b_xyz, &b_T, &b_out};
    PyObject *ret = NULL;
    float *buf = NULL;
    if (block < 1) {
        PyErr_SetString(PyExc_ValueError, "block: expected a positive block length");
        goto done;
    }
    Py_ssize_t M;
    if (get_mat(o_xyz, &b_xyz, "xyz", K_F32, 0, -1, 3, &M, NULL) < 0 || get_mat(o_T, &b_T, "T", K_F64, 0, 4, 4, NULL, NULL) < 0 ||
        get_vec(o_out, &b_out, "out", K_F64, 1, 3, NULL, NULL) < 0)
        goto done;
    buf = (float *)malloc(3 * (size_t)block * sizeof(float));
    if (!buf) {
        PyErr_NoMemory();
        goto done;
    }
    const float *xyz = (const float *)b_xyz.buf;
    const double *T = (const double *)b_T.buf;
    double *out = (double *)b_out.buf;
    float total[3] = {0.f, 0.f, 0.f};
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t s = 0; s < M; s += block) {
        Py_ssize_t n = M - s < block ? M - s : block;
        transform_block_f32(xyz + 3 * s, n, T, buf, buf + block, buf + 2 * block);
        for (int c = 0; c < 3; c++)
            total[c] += pairwise_sum_f32(buf + c * block, n);
    }
    Py_END_ALLOW_THREADS
    for (int c = 0; c < 3; c++)
        out[c] = (double)(total[c] / (float)M);
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(buf);
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}


/* Hash of a cell key for a table of 2^k slots (low bits used): the splitmix64 finaliser, so that
 * every bit of the key reaches the low bits (a plain multiply leaves the high coordinate out of
 * them, and cells differing only in x all collided). */
static inline size_t hash_key(int64_t key)
{
    uint64_t x = (uint64_t)key;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return (size_t)(x ^ (x >> 31));
}

/* nms_greedy(pts, dirs, cell, dist, dot_min, dot_max, removed)
 *
 * Greedy NMS over N rows already in score order (§4.1): row j is removed by an earlier row i
 * that is not removed itself iff ‖p_i − p_j‖ < dist and dot_min ≤ d_i·d_j ≤ dot_max (raw
 * directions, sequential float64 sums as in evaluator.nms). pts/dirs (N,3) float64, finite. Rows
 * are hashed into cubic cells of edge `cell` (≥ dist), so every pair closer than dist lies in
 * neighbouring cells. removed (N,) uint8 out.
 *
 * Each cell's rows are a linked list in decreasing row order. When row i (kept) visits a cell,
 * it stops at the first row ≤ i and cuts the list there (rows ≤ i are never candidates of a
 * later row), and it unlinks the rows it removes or finds removed: a row is visited at most once
 * after it stops being a candidate. The decisions are those of the plain double loop.
 */
static PyObject *nms_greedy(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_d, *o_r;
    double cell, dist, dmin, dmax;
    if (!PyArg_ParseTuple(args, "OOddddO", &o_p, &o_d, &cell, &dist, &dmin, &dmax, &o_r))
        return NULL;
    Py_buffer b_p = {0}, b_d = {0}, b_r = {0};
    Py_buffer *all[] = {&b_p, &b_d, &b_r};
    PyObject *ret = NULL;
    int64_t *slot_key = NULL, *head = NULL, *next = NULL, *cxyz = NULL;
    Py_ssize_t N;
    if (get_vec(o_r, &b_r, "removed", K_U8, 1, -1, &N, NULL) < 0 || get_mat(o_p, &b_p, "pts", K_F64, 0, N, 3, NULL, "removed") < 0 ||
        get_mat(o_d, &b_d, "dirs", K_F64, 0, N, 3, NULL, "removed") < 0)
        goto done;
    if (!(isfinite(cell) && cell > 0 && cell >= dist)) { /* else pairs closer than dist could be missed */
        PyErr_Format(PyExc_ValueError, "cell: expected a finite edge >= dist > 0, got cell %R, dist %R",
                     PyTuple_GET_ITEM(args, 2), PyTuple_GET_ITEM(args, 3));
        goto done;
    }
    if (check_finite((const double *)b_p.buf, 3 * N, "pts") < 0)
        goto done;
    const double *p = (const double *)b_p.buf, *d = (const double *)b_d.buf;
    uint8_t *removed = (uint8_t *)b_r.buf;
    size_t cap = 16;
    while (cap < 2 * (size_t)N)
        cap <<= 1;
    const size_t mask = cap - 1;
    slot_key = (int64_t *)malloc(cap * sizeof(int64_t));
    head = (int64_t *)malloc(cap * sizeof(int64_t));
    next = (int64_t *)malloc(((size_t)N + 1) * sizeof(int64_t));
    cxyz = (int64_t *)malloc(((size_t)N + 1) * 3 * sizeof(int64_t));
    if (!slot_key || !head || !next || !cxyz) {
        PyErr_NoMemory();
        goto done;
    }
    const int64_t S = (int64_t)1 << 21, OFF = (int64_t)1 << 20;
    const double far2 = dist * dist * (1 + 1e-9);
    Py_BEGIN_ALLOW_THREADS
    memset(removed, 0, (size_t)N);
    for (size_t i = 0; i < cap; i++) {
        slot_key[i] = -1; /* empty slot (keys are >= 0); a cut list keeps its slot */
        head[i] = -1;
    }
    /* each cell's rows as a linked list, built forwards: decreasing row order */
    for (Py_ssize_t j = 0; j < N; j++) {
        /* cell coordinates clamped to ±(2^20 − 2): rows beyond share the outermost cells, and any
         * two rows closer than `cell` still land in neighbouring cells */
        for (int a = 0; a < 3; a++) {
            double k = floor(p[3 * j + a] / cell);
            k = k < -(double)(OFF - 2) ? -(double)(OFF - 2) : (k > (double)(OFF - 2) ? (double)(OFF - 2) : k);
            cxyz[3 * j + a] = (int64_t)k + OFF;
        }
        int64_t key = (cxyz[3 * j] * S + cxyz[3 * j + 1]) * S + cxyz[3 * j + 2];
        size_t h = hash_key(key) & mask;
        while (slot_key[h] >= 0 && slot_key[h] != key)
            h = (h + 1) & mask;
        slot_key[h] = key;
        next[j] = head[h];
        head[h] = j;
    }
    for (Py_ssize_t i = 0; i < N; i++) {
        if (removed[i])
            continue;
        const double *pi = p + 3 * i, *di = d + 3 * i;
        for (int dx = -1; dx <= 1; dx++)
            for (int dy = -1; dy <= 1; dy++)
                for (int dz = -1; dz <= 1; dz++) {
                    int64_t key = ((cxyz[3 * i] + dx) * S + (cxyz[3 * i + 1] + dy)) * S + (cxyz[3 * i + 2] + dz);
                    size_t h = hash_key(key) & mask;
                    while (slot_key[h] >= 0 && slot_key[h] != key)
                        h = (h + 1) & mask;
                    if (slot_key[h] < 0)
                        continue; /* no row in that cell */
                    int64_t *link = head + h, j;
                    while ((j = *link) > i) {
                        if (!removed[j]) {
                            const double *pj = p + 3 * j, *dj = d + 3 * j;
                            double ex = pi[0] - pj[0], ey = pi[1] - pj[1], ez = pi[2] - pj[2];
                            double t2 = (ex * ex + ey * ey) + ez * ez;
                            /* far2 > dist² by far more than sqrt's rounding: t ≥ dist, no sqrt */
                            int keep = t2 > far2;
                            if (!keep) {
                                double t = sqrt(t2);
                                double dot = (di[0] * dj[0] + di[1] * dj[1]) + di[2] * dj[2];
                                keep = !(t < dist && dot >= dmin && dot <= dmax);
                            }
                            if (keep) {
                                link = next + j; /* stays a candidate of later rows */
                                continue;
                            }
                            removed[j] = 1;
                        }
                        *link = next[j]; /* removed: unlink */
                    }
                    *link = -1; /* rows <= i: never candidates again */
                }
    }
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(slot_key);
    free(head);
    free(next);
    free(cxyz);
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* cup_collisions(points, R, centers, box_lo, box_hi, scene, order, clusters, groups,
 *                cluster_spheres, group_spheres, table_x, table_y, table_z, T_ct, T_tc, params, collided)
 *
 * Collision of K suction cups (§4.4). points/centers/box_lo/box_hi (K,3) float64 camera frame
 * (centers: of each cup's bounding sphere; box: its object's model box ± margin); R (K,3,3) the
 * float32 cup frames as float64 (columns x, y, z). Obstacles: scene (N,3) model points (camera
 * frame) within the bounding sphere, visited by cluster as in nearest_points (cluster c is
 * order[clusters[c] .. clusters[c+1]] inside cluster_spheres[c]; group g, an object, is clusters
 * groups[g] .. groups[g+1] inside group_spheres[g]; a group or cluster whose sphere misses the
 * cup's is skipped), and the table grid (table frame: point (ix, iy, iz) is (table_x[ix],
 * table_y[iy], table_z[iz]), axes (nx,), (ny,), (nz,)) within a fixed index window around the
 * centre, mapped with T_tc; both
 * cropped strictly to the box. params = (bound_r, x0, y0, step, lo_z, hi_z, cup_radius,
 * min_depth, max_depth). collided (K,) uint8 out: whether any such point lies inside the cup
 * (the order of the visits does not matter).
 */
static PyObject *cup_collisions(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_R, *o_c, *o_lo, *o_hi, *o_s, *o_ord, *o_cl, *o_gr, *o_csp, *o_gsp, *o_tx, *o_ty, *o_tz, *o_ct,
        *o_tc, *o_par, *o_out;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOOOOOOO", &o_p, &o_R, &o_c, &o_lo, &o_hi, &o_s, &o_ord, &o_cl, &o_gr, &o_csp,
                          &o_gsp, &o_tx, &o_ty, &o_tz, &o_ct, &o_tc, &o_par, &o_out))
        return NULL;
    Py_buffer b_p = {0}, b_R = {0}, b_c = {0}, b_lo = {0}, b_hi = {0}, b_s = {0}, b_ord = {0}, b_cl = {0}, b_gr = {0},
              b_csp = {0}, b_gsp = {0}, b_tx = {0}, b_ty = {0}, b_tz = {0}, b_ct = {0}, b_tc = {0}, b_par = {0},
              b_out = {0};
    Py_buffer *all[] = {&b_p, &b_R, &b_c, &b_lo, &b_hi, &b_s, &b_ord, &b_cl, &b_gr, &b_csp, &b_gsp, &b_tx, &b_ty,
                        &b_tz, &b_ct, &b_tc, &b_par, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t K, N, C, G, nx, ny, nz;
    Py_ssize_t s_R[3] = {-1, 3, 3};
    if (get_vec(o_out, &b_out, "collided", K_U8, 1, -1, &K, NULL) < 0 || get_mat(o_s, &b_s, "scene", K_F64, 0, -1, 3, &N, NULL) < 0 ||
        get_vec(o_ord, &b_ord, "order", K_I64, 0, N, NULL, "scene") < 0 ||
        get_vec(o_cl, &b_cl, "clusters", K_I64, 0, -1, &C, NULL) < 0 || get_vec(o_gr, &b_gr, "groups", K_I64, 0, -1, &G, NULL) < 0 ||
        get_vec(o_tx, &b_tx, "table_x", K_F64, 0, -1, &nx, NULL) < 0 || get_vec(o_ty, &b_ty, "table_y", K_F64, 0, -1, &ny, NULL) < 0 ||
        get_vec(o_tz, &b_tz, "table_z", K_F64, 0, -1, &nz, NULL) < 0)
        goto done;
    C -= 1;
    G -= 1;
    if (C < 0 || G < 0) {
        PyErr_SetString(PyExc_ValueError, C < 0 ? "clusters: expected at least one offset" : "groups: expected at least one offset");
        goto done;
    }
    if (get_mat(o_csp, &b_csp, "cluster_spheres", K_F64, 0, C, 4, NULL, "clusters") < 0 ||
        get_mat(o_gsp, &b_gsp, "group_spheres", K_F64, 0, G, 4, NULL, "groups") < 0)
        goto done;
    const int64_t *order = (const int64_t *)b_ord.buf, *cl = (const int64_t *)b_cl.buf, *gr = (const int64_t *)b_gr.buf;
    const double *csp = (const double *)b_csp.buf, *gsp = (const double *)b_gsp.buf;
    if (check_offsets(cl, C, N, "clusters", "scene") < 0 || check_indices(order, N, N, "order") < 0 ||
        check_offsets(gr, G, C, "groups", "clusters") < 0)
        goto done;
    s_R[0] = K;
    if (get_mat(o_p, &b_p, "points", K_F64, 0, K, 3, NULL, "collided") < 0 || get_array(o_R, &b_R, "R", K_F64, 0, 3, s_R, "collided") < 0 ||
        get_mat(o_c, &b_c, "centers", K_F64, 0, K, 3, NULL, "collided") < 0 || get_mat(o_lo, &b_lo, "box_lo", K_F64, 0, K, 3, NULL, "collided") < 0 ||
        get_mat(o_hi, &b_hi, "box_hi", K_F64, 0, K, 3, NULL, "collided") < 0 ||
        get_mat(o_ct, &b_ct, "T_ct", K_F64, 0, 4, 4, NULL, NULL) < 0 || get_mat(o_tc, &b_tc, "T_tc", K_F64, 0, 4, 4, NULL, NULL) < 0 ||
        get_vec(o_par, &b_par, "params", K_F64, 0, 9, NULL, NULL) < 0)
        goto done;
    {
        /* the index window around each cup (w cells) is sized from bound_r / step */
        const double *pv = (const double *)b_par.buf;
        if (!(isfinite(pv[0]) && pv[0] >= 0 && isfinite(pv[3]) && pv[3] > 0 && 2 * pv[0] / pv[3] < 1e9)) {
            PyErr_Format(PyExc_ValueError, "params: expected bound_r >= 0 and step > 0, finite, bound_r/step < 5e8");
            goto done;
        }
    }
    const double *P = (const double *)b_p.buf, *RR = (const double *)b_R.buf, *CC = (const double *)b_c.buf;
    const double *LO = (const double *)b_lo.buf, *HI = (const double *)b_hi.buf, *S = (const double *)b_s.buf;
    const double *TX = (const double *)b_tx.buf, *TY = (const double *)b_ty.buf, *TZ = (const double *)b_tz.buf;
    const double *Tct = (const double *)b_ct.buf, *Ttc = (const double *)b_tc.buf;
    const double *par = (const double *)b_par.buf;
    uint8_t *out = (uint8_t *)b_out.buf;
    const double br = par[0], x0 = par[1], y0 = par[2], step = par[3], lo_z = par[4], hi_z = par[5];
    const double cr = par[6], dmin = par[7], dmax = par[8];
    const double br2 = (br + 1e-9) * (br + 1e-9);
    const int64_t w = (int64_t)ceil(2 * br / step) + 3;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < K; k++) {
        out[k] = 0;
        const double *c = CC + 3 * k, *p = P + 3 * k, *R = RR + 9 * k, *lo = LO + 3 * k, *hi = HI + 3 * k;
        if (!(isfinite(c[0]) && isfinite(c[1]) && isfinite(c[2])))
            continue;
        int hit = 0;
#define CUP_TEST(qx, qy, qz)                                                                          \
    do {                                                                                              \
        double rx = (qx) - p[0], ry = (qy) - p[1], rz = (qz) - p[2];                                  \
        double l0 = (rx * R[0] + ry * R[3]) + rz * R[6];                                              \
        double l1 = (rx * R[1] + ry * R[4]) + rz * R[7];                                              \
        double l2 = (rx * R[2] + ry * R[5]) + rz * R[8];                                              \
        if (sqrt(l1 * l1 + l2 * l2) < cr && l0 > dmin && l0 < dmax)                                   \
            hit = 1;                                                                                  \
    } while (0)
        for (Py_ssize_t g = 0; g < G && !hit; g++) {
            /* skip groups (objects), then clusters, whose bounding sphere misses the cup's */
            const double *bs = gsp + 4 * g;
            double fx = bs[0] - c[0], fy = bs[1] - c[1], fz = bs[2] - c[2], reach = bs[3] + br + 2e-9;
            if (fx * fx + fy * fy + fz * fz > reach * reach)
                continue;
            for (int64_t cc = gr[g]; cc < gr[g + 1] && !hit; cc++) {
                const double *cs = csp + 4 * cc;
                double hx = cs[0] - c[0], hy = cs[1] - c[1], hz = cs[2] - c[2], rc = cs[3] + br + 2e-9;
                if (hx * hx + hy * hy + hz * hz > rc * rc)
                    continue;
                for (int64_t m = cl[cc]; m < cl[cc + 1] && !hit; m++) {
                    const int64_t j = order[m];
                    double qx = S[3 * j], qy = S[3 * j + 1], qz = S[3 * j + 2];
                    double ex = qx - c[0], ey = qy - c[1], ez = qz - c[2];
                    if (ex * ex + ey * ey + ez * ez > br2)
                        continue;
                    if (!(qx > lo[0] && qx < hi[0] && qy > lo[1] && qy < hi[1] && qz > lo[2] && qz < hi[2]))
                        continue;
                    CUP_TEST(qx, qy, qz);
                }
            }
        }
        if (!hit) {
            /* centre in the table frame: the index window only needs to be a superset */
            double tx = ((c[0] * Tct[0] + c[1] * Tct[1]) + c[2] * Tct[2]) + Tct[3];
            double ty = ((c[0] * Tct[4] + c[1] * Tct[5]) + c[2] * Tct[6]) + Tct[7];
            double tz = ((c[0] * Tct[8] + c[1] * Tct[9]) + c[2] * Tct[10]) + Tct[11];
            const double tr2 = (br * (1 + 1e-5) + 1e-9) * (br * (1 + 1e-5) + 1e-9);
            /* only near the grid (this also keeps the integer conversions below in range) */
            int near = tz - br <= hi_z && tz + br >= lo_z && tx + br >= x0 - 2 * step &&
                       tx - br <= x0 + (nx + 1) * step && ty + br >= y0 - 2 * step && ty - br <= y0 + (ny + 1) * step;
            if (near) {
                int64_t ix0 = (int64_t)floor((tx - br - x0) / step) - 1;
                int64_t iy0 = (int64_t)floor((ty - br - y0) / step) - 1;
                /* outside the cup's sphere in the table frame too (with room for a table pose
                 * that is not exactly orthonormal): skip the transform. gx² + gy² + gz² is
                 * at least its partial sums, so whole rows and columns are skipped at once. */
                for (int64_t ix = ix0 < 0 ? 0 : ix0; ix < ix0 + w && ix < nx && !hit; ix++) {
                    double gx = TX[ix] - tx, sx = gx * gx;
                    if (sx > tr2)
                        continue;
                    for (int64_t iy = iy0 < 0 ? 0 : iy0; iy < iy0 + w && iy < ny && !hit; iy++) {
                        double gy = TY[iy] - ty, sxy = sx + gy * gy;
                        if (sxy > tr2)
                            continue;
                        for (int64_t iz = 0; iz < nz && !hit; iz++) {
                            double gz = TZ[iz] - tz;
                            if (sxy + gz * gz > tr2)
                                continue;
                            double qx, qy, qz;
                            to_camera(Ttc, TX[ix], TY[iy], TZ[iz], &qx, &qy, &qz);
                            if (!(qx > lo[0] && qx < hi[0] && qy > lo[1] && qy < hi[1] && qz > lo[2] && qz < hi[2]))
                                continue;
                            CUP_TEST(qx, qy, qz);
                        }
                    }
                }
            }
        }
#undef CUP_TEST
        out[k] = (uint8_t)hit;
    }
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* Whether every point of the sphere sp (centre, radius) is farther than `best` from x: its centre
 * is farther than best + radius (compared squared, with room for rounding). */
static inline int beyond_sphere(const double *x, const double *sp, double best)
{
    double ex = x[0] - sp[0], ey = x[1] - sp[1], ez = x[2] - sp[2];
    double reach = (best + sp[3]) * (1 + 1e-12) + 1e-15;
    return ex * ex + ey * ey + ez * ez > reach * reach;
}

/* Scan scene points order[j0..j1-1] for the nearest to x by sqrt((dx² + dy²) + dz²), lowest
 * index on equal distances; best, best2 and bi hold the running minimum (distance, its square,
 * index). The square only filters: points that cannot reach the best distance skip the sqrt
 * (distances that round to the same value have squares within a few ulps). */
static inline void nn_scan(const double *S, const int64_t *order, int64_t j0, int64_t j1, const double *x,
                           double *best, double *best2, int64_t *bi)
{
    for (int64_t m = j0; m < j1; m++) {
        int64_t j = order[m];
        double dx = S[3 * j] - x[0], dy = S[3 * j + 1] - x[1], dz = S[3 * j + 2] - x[2];
        double d2 = (dx * dx + dy * dy) + dz * dz;
        if (d2 <= *best2 * (1 + 1e-15)) {
            double d = sqrt(d2);
            if (d < *best || (d == *best && (j < *bi || *bi < 0))) { /* all-inf distances too */
                *best = d;
                *best2 = d2 < *best2 ? d2 : *best2;
                *bi = j;
            }
        }
    }
}

/* nearest_points(scene, order, clusters, groups, cluster_spheres, group_spheres, queries, out)
 *
 * For each query (Q,3) the index of its nearest scene point (N,3) (camera frame, metres): the
 * smallest sqrt((dx² + dy²) + dz²), the lowest index among equal distances (what a linear scan
 * finds). The points are grouped into small clusters: cluster c is order[clusters[c] ..
 * clusters[c+1]], inside the sphere cluster_spheres[c] = (cx, cy, cz, r); the clusters into
 * groups (the objects): group g is clusters groups[g] .. groups[g+1], inside group_spheres[g]
 * (both from cluster_spheres(); a sphere that does not hold its points gives wrong answers, never
 * an access outside the buffers). A query scans the cluster nearest to it in the group nearest
 * to it first, then every group and cluster whose sphere could hold a point as close as the best
 * so far. The answer does not depend on that order (ties go to the lowest index). out (Q,) int64.
 */
static PyObject *nearest_points(PyObject *self, PyObject *args)
{
    PyObject *o_s, *o_ord, *o_cl, *o_gr, *o_csp, *o_gsp, *o_q, *o_out;
    if (!PyArg_ParseTuple(args, "OOOOOOOO", &o_s, &o_ord, &o_cl, &o_gr, &o_csp, &o_gsp, &o_q, &o_out))
        return NULL;
    Py_buffer b_s = {0}, b_ord = {0}, b_cl = {0}, b_gr = {0}, b_csp = {0}, b_gsp = {0}, b_q = {0}, b_out = {0};
    Py_buffer *all[] = {&b_s, &b_ord, &b_cl, &b_gr, &b_csp, &b_gsp, &b_q, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t Q, N, C, G;
    if (get_vec(o_out, &b_out, "out", K_I64, 1, -1, &Q, NULL) < 0 || get_mat(o_s, &b_s, "scene", K_F64, 0, -1, 3, &N, NULL) < 0 ||
        get_vec(o_cl, &b_cl, "clusters", K_I64, 0, -1, &C, NULL) < 0 || get_mat(o_q, &b_q, "queries", K_F64, 0, Q, 3, NULL, "out") < 0 ||
        get_vec(o_ord, &b_ord, "order", K_I64, 0, N, NULL, "scene") < 0 || get_vec(o_gr, &b_gr, "groups", K_I64, 0, -1, &G, NULL) < 0)
        goto done;
    C -= 1;
    G -= 1;
    if (C < 1) {
        PyErr_SetString(PyExc_ValueError, "clusters: expected at least one cluster (C+1 >= 2 offsets)");
        goto done;
    }
    if (G < 1) {
        PyErr_SetString(PyExc_ValueError, "groups: expected at least one group (G+1 >= 2 offsets)");
        goto done;
    }
    if (get_mat(o_csp, &b_csp, "cluster_spheres", K_F64, 0, C, 4, NULL, "clusters") < 0 ||
        get_mat(o_gsp, &b_gsp, "group_spheres", K_F64, 0, G, 4, NULL, "groups") < 0)
        goto done;
    const double *S = (const double *)b_s.buf, *X = (const double *)b_q.buf;
    const double *sph = (const double *)b_csp.buf, *gsph = (const double *)b_gsp.buf;
    const int64_t *order = (const int64_t *)b_ord.buf, *cl = (const int64_t *)b_cl.buf, *gr = (const int64_t *)b_gr.buf;
    int64_t *out = (int64_t *)b_out.buf;
    if (check_offsets(cl, C, N, "clusters", "scene") < 0 || check_indices(order, N, N, "order") < 0 ||
        check_offsets(gr, G, C, "groups", "clusters") < 0)
        goto done;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t q = 0; q < Q; q++) {
        const double *x = X + 3 * q;
        double best = INFINITY, best2 = INFINITY;
        int64_t bi = -1;
        /* start in the group with the lowest bound (centre distance − radius), at its cluster
         * whose centre is nearest (any start is correct; a near one prunes the most) */
        Py_ssize_t g0 = -1;
        double g0_lb = INFINITY;
        for (Py_ssize_t g = 0; g < G; g++) {
            if (gr[g + 1] == gr[g])
                continue;
            const double *sp = gsph + 4 * g;
            double ex = x[0] - sp[0], ey = x[1] - sp[1], ez = x[2] - sp[2];
            double lb = sqrt(ex * ex + ey * ey + ez * ez) - sp[3];
            if (g0 < 0 || lb < g0_lb) {
                g0_lb = lb;
                g0 = g;
            }
        }
        Py_ssize_t first = gr[g0];
        double first_d2 = INFINITY;
        for (Py_ssize_t c = gr[g0]; c < gr[g0 + 1]; c++) {
            const double *sp = sph + 4 * c;
            double ex = x[0] - sp[0], ey = x[1] - sp[1], ez = x[2] - sp[2];
            double d2 = ex * ex + ey * ey + ez * ez;
            if (d2 < first_d2) {
                first_d2 = d2;
                first = c;
            }
        }
        nn_scan(S, order, cl[first], cl[first + 1], x, &best, &best2, &bi);
        for (Py_ssize_t k = 0; k < G; k++) {
            Py_ssize_t g = k == 0 ? g0 : (k <= g0 ? k - 1 : k); /* g0 first, then the others in order */
            if (g != g0 && beyond_sphere(x, gsph + 4 * g, best))
                continue;
            for (Py_ssize_t c = gr[g]; c < gr[g + 1]; c++) {
                if (c == first || beyond_sphere(x, sph + 4 * c, best))
                    continue;
                nn_scan(S, order, cl[c], cl[c + 1], x, &best, &best2, &bi);
            }
        }
        out[q] = bi;
    }
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* rim_bins(lx, ly, edges, out): the rim bin the seal kernel gives each point (x, y) of the
 * seal frame (int64 out, -1 on an edge) — exposed for the tests of fast_bin. */
static PyObject *rim_bins(PyObject *self, PyObject *args)
{
    PyObject *o_x, *o_y, *o_e, *o_out;
    if (!PyArg_ParseTuple(args, "OOOO", &o_x, &o_y, &o_e, &o_out))
        return NULL;
    Py_buffer b_x = {0}, b_y = {0}, b_e = {0}, b_out = {0};
    Py_buffer *all[] = {&b_x, &b_y, &b_e, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t n;
    if (get_vec(o_out, &b_out, "out", K_I64, 1, -1, &n, NULL) < 0 || get_vec(o_x, &b_x, "lx", K_F64, 0, n, NULL, "out") < 0 ||
        get_vec(o_y, &b_y, "ly", K_F64, 0, n, NULL, "out") < 0 || get_vec(o_e, &b_e, "edges", K_F64, 0, NBINS + 1, NULL, NULL) < 0)
        goto done;
    const double *x = (const double *)b_x.buf, *y = (const double *)b_y.buf, *e = (const double *)b_e.buf;
    int64_t *out = (int64_t *)b_out.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        int b = fast_bin(x[i], y[i]);
        out[i] = b == -2 ? bin_of(atan2(y[i], x[i]), e) : b;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* ============================================================================ per-view helpers
 * Small per-view passes of evaluator.scene (issue 17h), kept apart from the kernels above. */

/* cluster_spheres(scene, order, clusters, groups, cluster_spheres, group_spheres)
 *
 * Bounding spheres of the clusters and groups of nearest_points / cup_collisions: cluster c is
 * scene[order[clusters[c] .. clusters[c+1]]] (N,3), its sphere (C,4) out = (centre of its box,
 * largest distance from it, enlarged for rounding); group g is clusters groups[g] .. groups[g+1],
 * its sphere (G,4) out = (centre of the union of its clusters' boxes, the largest centre
 * distance + radius of its clusters, enlarged likewise). An empty cluster or group gets a NaN
 * centre (never skipped, nothing to visit).
 */
static PyObject *cluster_spheres(PyObject *self, PyObject *args)
{
    PyObject *o_s, *o_ord, *o_cl, *o_gr, *o_csp, *o_gsp;
    if (!PyArg_ParseTuple(args, "OOOOOO", &o_s, &o_ord, &o_cl, &o_gr, &o_csp, &o_gsp))
        return NULL;
    Py_buffer b_s = {0}, b_ord = {0}, b_cl = {0}, b_gr = {0}, b_csp = {0}, b_gsp = {0};
    Py_buffer *all[] = {&b_s, &b_ord, &b_cl, &b_gr, &b_csp, &b_gsp};
    PyObject *ret = NULL;
    double *box = NULL;
    Py_ssize_t N, C, G;
    if (get_mat(o_s, &b_s, "scene", K_F64, 0, -1, 3, &N, NULL) < 0 || get_vec(o_ord, &b_ord, "order", K_I64, 0, N, NULL, "scene") < 0 ||
        get_vec(o_cl, &b_cl, "clusters", K_I64, 0, -1, &C, NULL) < 0 || get_vec(o_gr, &b_gr, "groups", K_I64, 0, -1, &G, NULL) < 0)
        goto done;
    C -= 1;
    G -= 1;
    if (C < 0 || G < 0) {
        PyErr_SetString(PyExc_ValueError, C < 0 ? "clusters: expected at least one offset" : "groups: expected at least one offset");
        goto done;
    }
    if (get_mat(o_csp, &b_csp, "cluster_spheres", K_F64, 1, C, 4, NULL, "clusters") < 0 ||
        get_mat(o_gsp, &b_gsp, "group_spheres", K_F64, 1, G, 4, NULL, "groups") < 0)
        goto done;
    const double *S = (const double *)b_s.buf;
    const int64_t *order = (const int64_t *)b_ord.buf, *cl = (const int64_t *)b_cl.buf, *gr = (const int64_t *)b_gr.buf;
    double *sph = (double *)b_csp.buf, *gsph = (double *)b_gsp.buf;
    if (check_offsets(cl, C, N, "clusters", "scene") < 0 || check_indices(order, N, N, "order") < 0 ||
        check_offsets(gr, G, C, "groups", "clusters") < 0)
        goto done;
    box = (double *)malloc(((size_t)C + 1) * 6 * sizeof(double));
    if (!box) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t c = 0; c < C; c++) { /* box centre, farthest point */
        double *lo = box + 6 * c, *hi = lo + 3;
        for (int a = 0; a < 3; a++) {
            lo[a] = INFINITY;
            hi[a] = -INFINITY;
        }
        for (int64_t m = cl[c]; m < cl[c + 1]; m++)
            for (int a = 0; a < 3; a++) {
                double v = S[3 * order[m] + a];
                lo[a] = v < lo[a] ? v : lo[a];
                hi[a] = v > hi[a] ? v : hi[a];
            }
        double *sp = sph + 4 * c, r2 = 0;
        for (int a = 0; a < 3; a++)
            sp[a] = (lo[a] + hi[a]) / 2;
        for (int64_t m = cl[c]; m < cl[c + 1]; m++) {
            const double *v = S + 3 * order[m];
            double ex = v[0] - sp[0], ey = v[1] - sp[1], ez = v[2] - sp[2];
            double d2 = ex * ex + ey * ey + ez * ez;
            r2 = d2 > r2 ? d2 : r2;
        }
        sp[3] = sqrt(r2) * (1 + 1e-12) + 1e-15; /* covers the rounding of the distances above */
    }
    for (Py_ssize_t g = 0; g < G; g++) { /* union of the boxes; farthest cluster sphere */
        double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
        for (int64_t c = gr[g]; c < gr[g + 1]; c++)
            for (int a = 0; a < 3; a++) {
                lo[a] = box[6 * c + a] < lo[a] ? box[6 * c + a] : lo[a];
                hi[a] = box[6 * c + 3 + a] > hi[a] ? box[6 * c + 3 + a] : hi[a];
            }
        double *gp = gsph + 4 * g, r = 0;
        for (int a = 0; a < 3; a++)
            gp[a] = (lo[a] + hi[a]) / 2;
        for (int64_t c = gr[g]; c < gr[g + 1]; c++) {
            const double *sp = sph + 4 * c;
            double ex = sp[0] - gp[0], ey = sp[1] - gp[1], ez = sp[2] - gp[2];
            double d = sqrt(ex * ex + ey * ey + ez * ez) + sp[3];
            r = d > r ? d : r;
        }
        gp[3] = r * (1 + 1e-12) + 1e-15;
    }
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(box);
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* segment_boxes(points, starts, lo, hi)
 *
 * The box of each segment s of points (M,3), points[starts[s] .. starts[s+1]] ((S+1,) int64
 * offsets): lo/hi (S,3) out, the coordinates' minimum and maximum as np.minimum / np.maximum
 * reduce them (NaN if any coordinate is NaN); an empty segment gets (+inf, −inf).
 */
static PyObject *segment_boxes(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_st, *o_lo, *o_hi;
    if (!PyArg_ParseTuple(args, "OOOO", &o_p, &o_st, &o_lo, &o_hi))
        return NULL;
    Py_buffer b_p = {0}, b_st = {0}, b_lo = {0}, b_hi = {0};
    Py_buffer *all[] = {&b_p, &b_st, &b_lo, &b_hi};
    PyObject *ret = NULL;
    Py_ssize_t M, n;
    if (get_mat(o_p, &b_p, "points", K_F64, 0, -1, 3, &M, NULL) < 0 || get_vec(o_st, &b_st, "starts", K_I64, 0, -1, &n, NULL) < 0)
        goto done;
    n -= 1;
    if (n < 0) {
        PyErr_SetString(PyExc_ValueError, "starts: expected at least one offset");
        goto done;
    }
    if (get_mat(o_lo, &b_lo, "lo", K_F64, 1, n, 3, NULL, "starts") < 0 || get_mat(o_hi, &b_hi, "hi", K_F64, 1, n, 3, NULL, "starts") < 0)
        goto done;
    const int64_t *st = (const int64_t *)b_st.buf;
    if (check_offsets(st, n, M, "starts", "points") < 0)
        goto done;
    const double *P = (const double *)b_p.buf;
    double *LO = (double *)b_lo.buf, *HI = (double *)b_hi.buf;
    for (Py_ssize_t s = 0; s < n; s++) {
        double lo0 = INFINITY, lo1 = INFINITY, lo2 = INFINITY, hi0 = -INFINITY, hi1 = -INFINITY, hi2 = -INFINITY;
        int nan0 = 0, nan1 = 0, nan2 = 0;
        for (int64_t j = st[s]; j < st[s + 1]; j++) {
            double x = P[3 * j], y = P[3 * j + 1], z = P[3 * j + 2];
            lo0 = x < lo0 ? x : lo0, hi0 = x > hi0 ? x : hi0, nan0 |= x != x;
            lo1 = y < lo1 ? y : lo1, hi1 = y > hi1 ? y : hi1, nan1 |= y != y;
            lo2 = z < lo2 ? z : lo2, hi2 = z > hi2 ? z : hi2, nan2 |= z != z;
        }
        LO[3 * s] = nan0 ? NAN : lo0, LO[3 * s + 1] = nan1 ? NAN : lo1, LO[3 * s + 2] = nan2 ? NAN : lo2;
        HI[3 * s] = nan0 ? NAN : hi0, HI[3 * s + 1] = nan1 ? NAN : hi1, HI[3 * s + 2] = nan2 ? NAN : hi2;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* homo_product(h, T3, out): out = h @ T3 for homogeneous rows h (M,4) and T3 (4,3) (the first three
 * columns of a pose's transpose), float64, each entry the FMA chain over the four terms in order,
 * fma(h3, t3, fma(h2, t2, fma(h1, t1, h0·t0))) — the reference machine's matrix product, the
 * rounding of evaluator.fma.matmul and of to_camera, never the host's BLAS. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && !defined(SUCTIONBOARD_NO_CLONES)
__attribute__((target_clones("fma", "default")))
#endif
static void homo_loop(const double *H, const double *T, double *O, Py_ssize_t M)
{
    for (Py_ssize_t j = 0; j < M; j++) {
        const double *h = H + 4 * j;
        for (int c = 0; c < 3; c++)
            O[3 * j + c] = fma(h[3], T[9 + c], fma(h[2], T[6 + c], fma(h[1], T[3 + c], h[0] * T[c])));
    }
}

static PyObject *homo_product(PyObject *self, PyObject *args)
{
    PyObject *o_h, *o_t, *o_out;
    if (!PyArg_ParseTuple(args, "OOO", &o_h, &o_t, &o_out))
        return NULL;
    Py_buffer b_h = {0}, b_t = {0}, b_out = {0};
    Py_buffer *all[] = {&b_h, &b_t, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t M;
    if (get_mat(o_h, &b_h, "h", K_F64, 0, -1, 4, &M, NULL) < 0 || get_mat(o_t, &b_t, "T3", K_F64, 0, 4, 3, NULL, NULL) < 0 ||
        get_mat(o_out, &b_out, "out", K_F64, 1, M, 3, NULL, "h") < 0)
        goto done;
    Py_BEGIN_ALLOW_THREADS
    homo_loop((const double *)b_h.buf, (const double *)b_t.buf, (double *)b_out.buf, M);
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* fma_arrays(a, b, c, out): out = fma(a, b, c) elementwise (float64 vectors of one length), C's
 * correctly rounded fma() — evaluator.fma.fma's compiled form, so that the numpy code's explicit FMA
 * chains cost one call. Compiled with an FMA clone (the instruction) and the baseline (libm's). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && !defined(SUCTIONBOARD_NO_CLONES)
__attribute__((target_clones("fma", "default")))
#endif
static void fma_loop(const double *A, const double *B, const double *C, double *O, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        O[i] = fma(A[i], B[i], C[i]);
}

static PyObject *fma_arrays(PyObject *self, PyObject *args)
{
    PyObject *o_a, *o_b, *o_c, *o_out;
    if (!PyArg_ParseTuple(args, "OOOO", &o_a, &o_b, &o_c, &o_out))
        return NULL;
    Py_buffer b_a = {0}, b_b = {0}, b_c = {0}, b_out = {0};
    Py_buffer *all[] = {&b_a, &b_b, &b_c, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t n;
    if (get_vec(o_out, &b_out, "out", K_F64, 1, -1, &n, NULL) < 0 || get_vec(o_a, &b_a, "a", K_F64, 0, n, NULL, "out") < 0 ||
        get_vec(o_b, &b_b, "b", K_F64, 0, n, NULL, "out") < 0 || get_vec(o_c, &b_c, "c", K_F64, 0, n, NULL, "out") < 0)
        goto done;
    fma_loop((const double *)b_a.buf, (const double *)b_b.buf, (const double *)b_c.buf, (double *)b_out.buf, n);
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

/* dot3_rows(a, b, out): out[i] = fma(a_i2, b_i2, fma(a_i1, b_i1, a_i0·b_i0)) for rows of (K,3)
 * float64 — a 1×3 by 3×1 product as the reference machine's BLAS rounds it (the wrench's
 * (center − p) @ [x y z] and g @ [x y z], evaluator.wrench). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && !defined(SUCTIONBOARD_NO_CLONES)
__attribute__((target_clones("fma", "default")))
#endif
static void dot3_loop(const double *A, const double *B, double *O, Py_ssize_t K)
{
    for (Py_ssize_t i = 0; i < K; i++)
        O[i] = fma(A[3 * i + 2], B[3 * i + 2], fma(A[3 * i + 1], B[3 * i + 1], A[3 * i] * B[3 * i]));
}

static PyObject *dot3_rows(PyObject *self, PyObject *args)
{
    PyObject *o_a, *o_b, *o_out;
    if (!PyArg_ParseTuple(args, "OOO", &o_a, &o_b, &o_out))
        return NULL;
    Py_buffer b_a = {0}, b_b = {0}, b_out = {0};
    Py_buffer *all[] = {&b_a, &b_b, &b_out};
    PyObject *ret = NULL;
    Py_ssize_t K;
    if (get_vec(o_out, &b_out, "out", K_F64, 1, -1, &K, NULL) < 0 || get_mat(o_a, &b_a, "a", K_F64, 0, K, 3, NULL, "out") < 0 ||
        get_mat(o_b, &b_b, "b", K_F64, 0, K, 3, NULL, "out") < 0)
        goto done;
    dot3_loop((const double *)b_a.buf, (const double *)b_b.buf, (double *)b_out.buf, K);
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_all(all, sizeof(all) / sizeof(all[0]));
    return ret;
}

static PyMethodDef methods[] = {
    {"dot3_rows", dot3_rows, METH_VARARGS, "Row-wise 3-term FMA-chain dot products (see _kernels.c)."},
    {"fma_arrays", fma_arrays, METH_VARARGS, "Elementwise correctly rounded fma of float64 vectors (see _kernels.c)."},
    {"homo_product", homo_product, METH_VARARGS, "Homogeneous rows times a (4,3) pose block, FMA chains (see _kernels.c)."},
    {"rim_bins", rim_bins, METH_VARARGS, "Rim bins as the seal kernel computes them (for tests)."},
    {"nearest_points", nearest_points, METH_VARARGS, "Nearest scene point of each query (see _kernels.c)."},
    {"seal_profiles", seal_profiles, METH_VARARGS, "Rim height profiles of one object's suctions (see _kernels.c)."},
    {"center_f32", center_f32, METH_VARARGS, "Official wrench centre of a float32 cloud (see _kernels.c)."},
    {"nms_greedy", nms_greedy, METH_VARARGS, "Greedy NMS over score-ordered rows (see _kernels.c)."},
    {"cup_collisions", cup_collisions, METH_VARARGS, "Cup collision flags against scene and table (see _kernels.c)."},
    {"cluster_spheres", cluster_spheres, METH_VARARGS, "Bounding spheres of point clusters and groups (see _kernels.c)."},
    {"segment_boxes", segment_boxes, METH_VARARGS, "Boxes of consecutive point segments (see _kernels.c)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "evaluator._kernels", "Compiled evaluator loops.", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void)
{
    for (int k = 1; k < 9; k++)
        TAN5[k] = tan(k * (M_PI / 36));
    TAN5[0] = 0.0;
    TAN5[9] = 1.0;
    return PyModule_Create(&module);
}
