/*
 * C99 kernel of the fixed-point flow core. Bit-identical to robotapp/flow/reference.py,
 * which is the specification: every function here names the reference function it mirrors.
 * Integer arithmetic only. Uses the buffer protocol (no NumPy headers at build time).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__GNUC__) || defined(__clang__)
#define ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define ALWAYS_INLINE inline
#endif

/* The two entry points are compiled twice on x86-64 Linux with GCC, for the baseline
   instruction set and for AVX2, and the loader picks the clone the CPU runs (ifunc);
   `flatten` inlines every kernel function into each clone, so the whole kernel gets the
   wider vectors. Other targets (aarch64 has NEON as its baseline) build it once. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define KERNEL_ENTRY __attribute__((flatten, target_clones("avx2", "default")))
#elif defined(__GNUC__) || defined(__clang__)
#define KERNEL_ENTRY __attribute__((flatten))
#else
#define KERNEL_ENTRY
#endif

#define MIN_LEVEL_SIZE_PX 8
#define MAX_SIDE_PX 32767  /* the cell maxima keep rows in uint16; FlowCore checks it too */
#define MAX_STEP_Q8 256
#define MAX_SEARCH_RADIUS 15
#define MAX_PATCH_RADIUS 7
#define MAX_REFINE_RADIUS 7
#define MAX_LEVELS 8
#define GE_MAX (2 * MAX_SEARCH_RADIUS + 3)
#define PATCH_MAX ((2 * MAX_PATCH_RADIUS + 1) * (2 * MAX_PATCH_RADIUS + 1))
#define WIN_SIDE_MAX (2 * MAX_REFINE_RADIUS + 1)
#define WIN_MAX (WIN_SIDE_MAX * WIN_SIDE_MAX)

typedef struct {
    int search_radius, patch_radius, levels, min_gradient, max_points, cell_px;
    int refine_radius, refine_iters, grid_cell_px, coarse_refine_iters;
} params_t;

typedef struct {
    int h, w;
    uint8_t *s0, *s1;  /* smoothed prev and curr of the level */
} level_t;

static inline int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }
static inline int absi(int v) { return v < 0 ? -v : v; }
/* floor(x / 256) without relying on the sign behaviour of >> */
static inline int32_t floor_div256(int32_t x) { return x >= 0 ? (x >> 8) : -((-x + 255) >> 8); }
/* reference.div_round: nearest, halves away from zero; d > 0 */
static inline int64_t div_round(int64_t n, int64_t d) {
    int64_t q = ((n < 0 ? -n : n) + d / 2) / d;
    return n < 0 ? -q : q;
}
/* floor(a / b) for b > 0 */
static inline int32_t floordiv(int32_t a, int32_t b) {
    int32_t q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}
static int64_t isqrt64(int64_t n) {
    int64_t x = 0, bit = (int64_t)1 << 62;
    while (bit > n) bit >>= 2;
    while (bit) {
        if (n >= x + bit) { n -= x + bit; x = (x >> 1) + bit; } else { x >>= 1; }
        bit >>= 2;
    }
    return x;
}

/* GCC/Clang vector extensions: the same code gives SSE, AVX2 or NEON vectors (and the
   same integer results); other compilers (and GCC < 12, which lacks
   __builtin_shufflevector) take the scalar loops; -DFLOWCORE_SCALAR forces them (tests). */
#if !defined(FLOWCORE_SCALAR) && (defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12)) && \
    defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define HAVE_VECTOR_EXT 1
typedef int16_t v8i16 __attribute__((vector_size(16)));
typedef uint16_t v8u16 __attribute__((vector_size(16)));
typedef int32_t v8i32 __attribute__((vector_size(32)));
typedef uint64_t v2u64 __attribute__((vector_size(16)));
typedef uint8_t v16u8 __attribute__((vector_size(16)));
typedef int16_t v16i16 __attribute__((vector_size(32)));
typedef uint64_t v4u64 __attribute__((vector_size(32)));
/* 8 bytes at p, zero-extended to 8 int16 lanes: one 8-byte load and one interleave with
   zeros (little-endian lanes), which compilers emit as movq + punpcklbw (or NEON uxtl) */
static ALWAYS_INLINE v8i16 load8_u8(const uint8_t *p) {
    uint64_t q;
    memcpy(&q, p, 8);
    v2u64 v = {q, 0};
    v16u8 b = (v16u8)v, z = {0};
    return (v8i16)__builtin_shufflevector(b, z, 0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
}
/* 16 bytes at p, zero-extended to 16 int16 lanes (AVX2: one vpmovzxbw); through a
   pointer, since returning a 32-byte vector has no fixed ABI on the baseline target */
static ALWAYS_INLINE void load16_u8(v16i16 *o, const uint8_t *p) {
    v16u8 b;
    memcpy(&b, p, 16);
    *o = __builtin_convertvector(b, v16i16);
}
#endif

/* reference.smooth_u8 and half_u8, fused per row. The binomial is separable and exact in
   integers (<= 16 x 255), so each source row is filtered horizontally once into a ring of
   three u16 rows (<= 4 x 255), and each output row is the vertical [1 2 1] of the ring:
   the same values as the reference. A coarser level's source row is made on the fly from
   two rows of the finer smoothed level (half_row), so no half-size frame is stored and
   each row is read once. Whole-row loops index with size_t: Python builds with -fwrapv,
   under which int index arithmetic may wrap and the compiler will not vectorise. */
#ifdef HAVE_VECTOR_EXT
typedef uint16_t v16u16 __attribute__((vector_size(32)));
#endif

/* The horizontal [1 2 1] of row r (replicated border), u8 -> u16 (<= 4 x 255), into a
   ring row o of RING_ROW(w) entries. Vector layout (w >= 34): chunk c covers pixels
   [s_c, s_c + 32) with s_c = min(1 + 32 c, w - 33) (the last one overlaps its neighbour:
   the same values) and fills o[32 c, 32 c + 32): 16 lanes for its even pixels, then 16 for
   its odd ones. Reading 32 bytes as 16 u16 lanes gives the even pixel in the low byte and
   the odd one in the high byte (little-endian), so the taps need no shuffle, and the
   vertical pass packs even | odd << 8 straight back into pixel order. The border pixels
   0 and w - 1 go to o[32 n] and o[32 n + 1]. Without vectors (or w < 34): o[x], plain. */
#define RING_ROW(w) ((size_t)(w) + 48)
/* A run of n >= 32 pixels in 32-pixel chunks, the last one overlapping its neighbour; 0
   chunks (the plain loops) without vectors or for shorter runs. */
static inline int chunks32(int n) {
#ifdef HAVE_VECTOR_EXT
    return n >= 32 ? (n + 31) / 32 : 0;
#else
    (void)n;
    return 0;
#endif
}
static inline size_t chunk_at(int c, int n) { return (size_t)(32 * c < n - 32 ? 32 * c : n - 32); }
/* the smoothing's runs are the pixels [1, w - 1), which have both neighbours */
static inline int smooth_chunks(int w) { return chunks32(w - 2); }
static inline size_t chunk_start(int c, int w) { return 1 + chunk_at(c, w - 2); }

static void hsmooth_row(const uint8_t *restrict r, int w, uint16_t *restrict o) {
    int nch = smooth_chunks(w);
    if (w == 1) { o[0] = (uint16_t)(4 * r[0]); return; }
#ifdef HAVE_VECTOR_EXT
    if (nch) {
        for (int c = 0; c < nch; ++c) {
            const uint8_t *q = r + chunk_start(c, w);
            v16u16 A, B, C;  /* bytes q-1.., q.., q+1.. */
            memcpy(&A, q - 1, 32); memcpy(&B, q, 32); memcpy(&C, q + 1, 32);
            v16u16 be = B & 255, bo = B >> 8;  /* q[2i], q[2i+1] */
            v16u16 E = (A & 255) + (be << 1) + bo, O = be + (bo << 1) + (C >> 8);
            memcpy(o + 32 * c, &E, 32); memcpy(o + 32 * c + 16, &O, 32);
        }
        o[32 * nch] = (uint16_t)(3 * r[0] + r[1]);
        o[32 * nch + 1] = (uint16_t)(r[w - 2] + 3 * r[w - 1]);
        return;
    }
#endif
    (void)nch;
    o[0] = (uint16_t)(3 * r[0] + r[1]);
    for (size_t x = 1; x + 1 < (size_t)w; ++x) o[x] = (uint16_t)(r[x - 1] + 2 * r[x] + r[x + 1]);
    o[w - 1] = (uint16_t)(r[w - 2] + 3 * r[w - 1]);
}

/* one output row: (a + 2 b + c + 8) >> 4 of three ring rows (hsmooth_row's layout) */
static void vsmooth_row(const uint16_t *a, const uint16_t *b, const uint16_t *c, int w,
                        uint8_t *restrict d) {
    int nch = smooth_chunks(w);
#ifdef HAVE_VECTOR_EXT
    if (nch) {
        for (int k = 0; k < nch; ++k) {
            v16u16 ae, ao, be, bo, ce, co;
            memcpy(&ae, a + 32 * k, 32); memcpy(&ao, a + 32 * k + 16, 32);
            memcpy(&be, b + 32 * k, 32); memcpy(&bo, b + 32 * k + 16, 32);
            memcpy(&ce, c + 32 * k, 32); memcpy(&co, c + 32 * k + 16, 32);
            v16u16 e = (ae + (be << 1) + ce + 8) >> 4, o = (ao + (bo << 1) + co + 8) >> 4;
            v16u16 px = e | (o << 8);  /* <= 255 each: bytes even, odd */
            memcpy(d + chunk_start(k, w), &px, 32);
        }
        size_t i = 32 * (size_t)nch;
        d[0] = (uint8_t)((a[i] + 2 * b[i] + c[i] + 8) >> 4);
        d[w - 1] = (uint8_t)((a[i + 1] + 2 * b[i + 1] + c[i + 1] + 8) >> 4);
        return;
    }
#endif
    (void)nch;
    for (size_t x = 0; x < (size_t)w; ++x) d[x] = (uint8_t)((a[x] + 2 * b[x] + c[x] + 8) >> 4);
}

/* one row of reference.half_u8: (2x2 sum + 2) >> 2 of rows a, b, w2 outputs. Vectors read
   32 bytes as 16 u16 lanes: the low byte of a lane is the even pixel, the high byte the
   odd one (little-endian), so the pairs add without a shuffle. */
static void half_row(const uint8_t *restrict a, const uint8_t *restrict b, int w2,
                     uint8_t *restrict d) {
    size_t x = 0;
#ifdef HAVE_VECTOR_EXT
    for (; x + 16 <= (size_t)w2; x += 16) {
        v16u16 p, q;
        memcpy(&p, a + 2 * x, 32); memcpy(&q, b + 2 * x, 32);
        v16u16 s = (p & 255) + (p >> 8) + (q & 255) + (q >> 8) + 2;
        v16u8 o = __builtin_convertvector(s >> 2, v16u8);
        memcpy(d + x, &o, 16);
    }
#endif
    for (; x < (size_t)w2; ++x)
        d[x] = (uint8_t)((a[2 * x] + a[2 * x + 1] + b[2 * x] + b[2 * x + 1] + 2) >> 2);
}

/* reference.gradients at one pixel inside the frame (replicated border): the kernel never
   stores gradient images. Selection streams |Ex| + |Ey| row by row (cellmax_row), and each
   tracked point computes the few features its windows read (feature_window), so a frame
   keeps only its smoothed levels (uint8), which stay in cache even at VGA. */
static inline int32_t ex_at(const uint8_t *s, int w, int x, int y) {
    const uint8_t *r = s + (size_t)y * w;
    return (int32_t)r[x + 1 < w ? x + 1 : w - 1] - (int32_t)r[x > 0 ? x - 1 : 0];
}
static inline int32_t ey_at(const uint8_t *s, int h, int w, int x, int y) {
    return (int32_t)s[(size_t)(y + 1 < h ? y + 1 : h - 1) * w + x] - (int32_t)s[(size_t)(y > 0 ? y - 1 : 0) * w + x];
}

/* reference.select_points and grid_points: the strongest pixel by |Ex| + |Ey| (<= 510) of
   each cell, the first in raster order on ties. The cells tile columns [x0, x1) and rows
   [y0, y1) in bands of `cell` rows. The rows of a smoothed frame are fed in order
   (cellmax_row; smooth_level does it while they are still in cache), and each folds its
   strengths into the band's per-column maximum and the first band row reaching it, so no
   strength is stored. For cells of at most 64 rows (the default setting up to about
   1080p) one int16 key holds both, strength << rb | (2^rb - 1 - row) (<= 510 x 64 + 63),
   so the fold is one compare and one select; larger cells keep the row apart (in uint16,
   relative to the band: frames are at most 32767 px a side). At a band's last row each
   cell reduces its columns in one pass: the greatest maximum, then the least (row, column)
   among the columns holding it.
   Columns [xa, xb) have both neighbours inside the frame; with vectors they go in 32-px
   chunks (chunk_at), and a chunk's slots are 16 for its even columns then 16 for its odd
   ones: 32 bytes read as 16 u16 lanes give the even pixel in the low byte and the odd one
   in the high byte, so no shuffle is needed (as in hsmooth_row). A column of two chunks
   gets the same values in both. The border columns 0 and w - 1 (grids only) follow. The
   reduction reads the slots through a column -> slot map, so they are never reordered. */
typedef struct {
    int x0, x1, y0, y1, cell, nx;     /* the region and the cell size; cells per band */
    int xa, xb, nch, nvs;             /* vector columns, their chunks and slots */
    int rb;                           /* the key's row bits (1..6), 0: rows kept in cr */
    int16_t *cm;                      /* per slot: the band's maxima (keys if rb) */
    uint16_t *cr;                     /* and the first band row reaching them (if !rb) */
    uint16_t *slot;                   /* per column x - x0: its slot */
    int16_t *best; int32_t *bx, *by;  /* per cell, row-major */
} cellmax_t;

/* scratch: 3 RING_ROW(w) uint16 of the frame's width w, shared by every cellmax_t: each
   uses it only while its frame is smoothed (cellmax_row fills the map at its first row) */
static void cellmax_init(cellmax_t *c, int w, int x0, int x1, int y0, int y1, int cell, uint16_t *scratch,
                         int16_t *best, int32_t *bx, int32_t *by) {
    c->x0 = x0; c->x1 = x1; c->y0 = y0; c->y1 = y1; c->cell = cell;
    c->rb = 1;
    while ((1 << c->rb) < cell) ++c->rb;
    if (c->rb > 6) c->rb = 0;
    c->nx = (x1 - x0 + cell - 1) / cell;
    c->xa = x0 > 1 ? x0 : 1; c->xb = x1 < w - 1 ? x1 : w - 1;
    int nv = c->xb > c->xa ? c->xb - c->xa : 0;
    c->nch = chunks32(nv); c->nvs = c->nch ? 32 * c->nch : nv;
    c->cm = (int16_t *)scratch; c->cr = scratch + RING_ROW(w);
    c->slot = scratch + 2 * RING_ROW(w);
    c->best = best; c->bx = bx; c->by = by;
}

/* the column -> slot map (see cellmax_t) */
static void cellmax_map(cellmax_t *c) {
    int nv = c->xb - c->xa;
    uint16_t *m = c->slot + (c->xa - c->x0);
    for (int k = 0; k < c->nch; ++k) {  /* the overlapping last chunk maps to the same values */
        size_t x = chunk_at(k, nv);
        for (int i = 0; i < 32; ++i) m[x + i] = (uint16_t)(32 * k + (i & 1) * 16 + i / 2);
    }
    if (!c->nch)
        for (int i = 0; i < nv; ++i) m[i] = (uint16_t)i;
    if (c->x0 < c->xa) c->slot[0] = (uint16_t)c->nvs;
    if (c->xb < c->x1) c->slot[c->x1 - 1 - c->x0] = (uint16_t)(c->nvs + 1);
}

#ifdef HAVE_VECTOR_EXT
/* fold the 16 strengths |ex| + |ey| of band row ry into the slots at cm, cr; rk is the
   key's row part 2^rb - 1 - ry if rb, else ry (vectors passed by pointer: a 32-byte vector
   has no fixed ABI on the baseline target) */
static ALWAYS_INLINE void cellmax_lanes(int16_t *cm, uint16_t *cr, const v16i16 *ex, const v16i16 *ey,
                                        const v16i16 *rk, int rb) {
    v16i16 sx = *ex >> 15, sy = *ey >> 15;  /* |a| = (a ^ sign) - sign */
    v16i16 m = ((*ex ^ sx) - sx) + ((*ey ^ sy) - sy), c, q;
    memcpy(&c, cm, 32);
    if (rb) {
        v16i16 key = (m << rb) | *rk, gt = key > c;
        c = (key & gt) | (c & ~gt);
    } else {
        memcpy(&q, cr, 32);
        v16i16 gt = m > c;  /* lanes -1 where m is a new maximum */
        c = (m & gt) | (c & ~gt); q = (*rk & gt) | (q & ~gt);
        memcpy(cr, &q, 32);
    }
    memcpy(cm, &c, 32);
}
#endif

static inline void cellmax_px(const cellmax_t *c, int m, int ry, int i) {
    if (c->rb) {
        int16_t key = (int16_t)(m << c->rb | ((1 << c->rb) - 1 - ry));
        if (key > c->cm[i]) c->cm[i] = key;
    } else if (m > c->cm[i]) {
        c->cm[i] = (int16_t)m; c->cr[i] = (uint16_t)ry;
    }
}

/* the cells of band `band` (rows from yb) from the slots: per cell the greatest key
   (the slot's key if rb, else strength << 16 | (65535 - row); strengths >= 0 after a
   band), the first column on ties, so no branch depends on the data */
static void cellmax_reduce(cellmax_t *c, int band, int yb) {
    int n = c->x1 - c->x0, sh = c->rb ? c->rb : 16;
    const int32_t rmax = (1 << sh) - 1;
    const int16_t *cm = c->cm;
    const uint16_t *cr = c->cr, *slot = c->slot;
    for (int q = 0; q < c->nx; ++q) {
        int xs = q * c->cell, xe = xs + c->cell < n ? xs + c->cell : n;
        int32_t bk = -1; int bxx = xs;
        for (int x = xs; x < xe; ++x) {
            int sl = slot[x];
            int32_t key = c->rb ? cm[sl] : (int32_t)cm[sl] * 65536 + (65535 - cr[sl]);
            bxx = key > bk ? x : bxx;
            bk = key > bk ? key : bk;
        }
        size_t o = (size_t)band * c->nx + q;
        c->best[o] = (int16_t)(bk >> sh); c->bx[o] = c->x0 + bxx; c->by[o] = yb + rmax - (bk & rmax);
    }
}

/* row y of the smoothed frame s (rows y - 1 .. y + 1 must exist) */
static void cellmax_row(cellmax_t *c, const uint8_t *s, int h, int w, int y) {
    if (y < c->y0 || y >= c->y1) return;
    int band = (y - c->y0) / c->cell, yb = c->y0 + band * c->cell;
    int ye = yb + c->cell < c->y1 ? yb + c->cell : c->y1;
    int ry = y - yb;
    if (y == c->y0) cellmax_map(c);
    if (y == yb) {  /* below every strength: the band's first row sets every slot */
        for (int k = 0; k < c->nvs + 2; ++k) c->cm[k] = -1;
        if (!c->rb)
            for (int k = 0; k < c->nvs + 2; ++k) c->cr[k] = 0;
    }
    const uint8_t *r = s + (size_t)y * w;
    const uint8_t *up = s + (size_t)(y > 0 ? y - 1 : 0) * w, *dn = s + (size_t)(y + 1 < h ? y + 1 : h - 1) * w;
    const int xa = c->xa, nv = c->xb - c->xa;
#ifdef HAVE_VECTOR_EXT
    const int rb = c->rb;
    int16_t *restrict cm = c->cm;
    uint16_t *restrict cr = c->cr;
    const v16i16 vrk = (v16i16){0} + (int16_t)(rb ? (1 << rb) - 1 - ry : ry);
    for (int k = 0; k < c->nch; ++k) {
        size_t x = (size_t)xa + chunk_at(k, nv);
        v16u16 A, B, D, U;  /* bytes x+1.., x-1.. of the row; x.. below and above */
        memcpy(&A, r + x + 1, 32); memcpy(&B, r + x - 1, 32);
        memcpy(&D, dn + x, 32); memcpy(&U, up + x, 32);
        v16i16 exe = (v16i16)(A & 255) - (v16i16)(B & 255), exo = (v16i16)(A >> 8) - (v16i16)(B >> 8);
        v16i16 eye = (v16i16)(D & 255) - (v16i16)(U & 255), eyo = (v16i16)(D >> 8) - (v16i16)(U >> 8);
        cellmax_lanes(cm + 32 * k, cr + 32 * k, &exe, &eye, &vrk, rb);
        cellmax_lanes(cm + 32 * k + 16, cr + 32 * k + 16, &exo, &eyo, &vrk, rb);
    }
#endif
    if (!c->nch)
        for (int i = 0; i < nv; ++i) {
            size_t x = (size_t)(xa + i);
            int a = r[x + 1] - r[x - 1], b = dn[x] - up[x];
            cellmax_px(c, absi(a) + absi(b), ry, i);
        }
    /* the border columns, Ex with the replicated border */
    if (c->x0 < xa) cellmax_px(c, absi(ex_at(s, w, c->x0, y)) + absi(dn[c->x0] - up[c->x0]), ry, c->nvs);
    if (c->xb < c->x1) {
        int x = c->x1 - 1;
        cellmax_px(c, absi(ex_at(s, w, x, y)) + absi(dn[x] - up[x]), ry, c->nvs + 1);
    }
    if (y == ye - 1) cellmax_reduce(c, band, yb);
}

/* dst (h x w) = smooth_u8(src) if fine_w == 0, else smooth_u8(half_u8(src)) with src the
   finer level (row stride fine_w). scratch: 4 RING_ROW(w) uint16 (the ring, then a line).
   If cmx is not NULL, each output row is fed to it two rows later, once the stores of its
   neighbours are done (a load across a store still in flight would stall), while the
   rows are still in cache. */
static void smooth_level(const uint8_t *src, int fine_w, int h, int w, uint8_t *restrict dst,
                         uint16_t *scratch, cellmax_t *cmx) {
    uint16_t *ring[3] = {scratch, scratch + RING_ROW(w), scratch + 2 * RING_ROW(w)};
    uint8_t *line = (uint8_t *)(scratch + 3 * RING_ROW(w));
    for (int y = -1; y < h; ++y) {
        int sy = y + 1;  /* the source row this step adds to the ring */
        if (sy < h) {
            const uint8_t *r = src + (size_t)sy * w;
            if (fine_w) {
                r = line;
                half_row(src + (size_t)(2 * sy) * fine_w, src + (size_t)(2 * sy + 1) * fine_w, w, line);
            }
            hsmooth_row(r, w, ring[sy % 3]);
        }
        if (y < 0) continue;
        vsmooth_row(ring[(y > 0 ? y - 1 : 0) % 3], ring[y % 3], ring[(y + 1 < h ? y + 1 : h - 1) % 3], w,
                    dst + (size_t)y * w);
        if (cmx && y >= 2) cellmax_row(cmx, dst, h, w, y - 2);
    }
    if (cmx)
        for (int y = h - 2 > 0 ? h - 2 : 0; y < h; ++y) cellmax_row(cmx, dst, h, w, y);
}

static void smooth_u8(const uint8_t *src, int h, int w, uint8_t *restrict dst, uint16_t *scratch) {
    smooth_level(src, 0, h, w, dst, scratch, NULL);
}

static int levels_used(int h, int w, int levels) {
    int n = 1;
    while (n < levels && (h >> n) >= MIN_LEVEL_SIZE_PX && (w >> n) >= MIN_LEVEL_SIZE_PX) ++n;
    return n;
}

/* reference.select_points in two steps: select_begin sizes the cells of the interior (a
   margin left out) and sets up c, which the smoothing of level 0's prev feeds; select_end
   keeps the cells at least min_gradient and, if more than max_points (and cap) qualify,
   the strongest (the earlier cells on ties at the cut), x, y in cell order. select_begin
   returns 1 if there is no interior (no points), -1 on allocation failure, else 0. */
static int select_begin(cellmax_t *c, int h, int w, const params_t *p, int margin, uint16_t *scratch) {
    int ih = h - 2 * margin, iw = w - 2 * margin;
    if (ih <= 0 || iw <= 0) return 1;
    int cell = p->cell_px;
    if (cell <= 0) {
        int64_t q = isqrt64(((int64_t)ih * iw) / p->max_points);
        cell = q < 1 ? 1 : (int)q;
    }
    size_t ncell = (size_t)((ih + cell - 1) / cell) * (size_t)((iw + cell - 1) / cell);
    int32_t *b = malloc(ncell * (2 * sizeof(int32_t) + sizeof(int16_t)));
    if (!b) return -1;
    cellmax_init(c, w, margin, margin + iw, margin, margin + ih, cell, scratch,
                 (int16_t *)(b + 2 * ncell), b, b + ncell);
    return 0;
}

static int select_end(cellmax_t *c, const params_t *p, int32_t *xs, int32_t *ys, int cap) {
    int ncell = ((c->y1 - c->y0 + c->cell - 1) / c->cell) * c->nx;
    int32_t *bx = c->bx, *by = c->by;
    int16_t *bm = c->best;
    int n = 0;
    int64_t hist[511];
    memset(hist, 0, sizeof hist);
    for (int k = 0; k < ncell; ++k) {  /* squeeze out the cells below min_gradient */
        int best = bm[k];
        if (best >= p->min_gradient) {
            bx[n] = bx[k]; by[n] = by[k]; bm[n] = (int16_t)best;
            hist[best]++;
            ++n;
        }
    }
    int k = p->max_points < cap ? p->max_points : cap, out = 0;
    if (n <= k) {
        memcpy(xs, bx, n * sizeof(int32_t)); memcpy(ys, by, n * sizeof(int32_t)); out = n;
    } else {
        /* t: the k-th largest strength; keep all above it and the earliest cells at it */
        int64_t ge = 0; int t = 510;
        for (; t >= 0; --t) { ge += hist[t]; if (ge >= k) break; }
        int64_t ties = k - (ge - hist[t]);
        for (int i = 0; i < n; ++i) {
            if (bm[i] > t || (bm[i] == t && ties-- > 0)) { xs[out] = bx[i]; ys[out] = by[i]; ++out; }
        }
    }
    free(bx);  /* the block select_begin allocated */
    return out;
}

/* The gradient features Ex, Ey of s on the ww x wh window at (X0, Y0) (row stride ww),
   each at the coordinates clamped into the frame, exactly what reference._gather of the
   gradient images reads: window reads then never clamp. Interior windows (one pixel clear
   of every side) take 8 lanes at a time; the others clamp each row and column once, into
   index tables, not each pixel (coarse levels have many points near a side).
   ww, wh <= FW_MAX. */
#define FW_MAX (GE_MAX + 2 * MAX_PATCH_RADIUS + 1)
static void feature_window(const uint8_t *s, int h, int w, int X0, int Y0, int ww, int wh,
                           int16_t *restrict gx, int16_t *restrict gy) {
    if (X0 >= 1 && X0 + ww < w && Y0 >= 1 && Y0 + wh < h) {
        for (int j = 0; j < wh; ++j) {
            const uint8_t *r = s + (size_t)(Y0 + j) * w + X0;
            const uint8_t *up = r - w, *dn = r + w;
            int16_t *restrict ox = gx + j * ww, *restrict oy = gy + j * ww;
            int i = 0;
#ifdef HAVE_VECTOR_EXT
            if (ww >= 8) {
                /* the last chunk ends at ww, overlapping the previous one (same values) */
                for (int last = 0; !last; i += 8) {
                    if (i + 8 >= ww) { i = ww - 8; last = 1; }
                    v8i16 a = load8_u8(r + i + 1) - load8_u8(r + i - 1);
                    v8i16 b = load8_u8(dn + i) - load8_u8(up + i);
                    memcpy(ox + i, &a, 16); memcpy(oy + i, &b, 16);
                }
                continue;
            }
#endif
            for (; i < ww; ++i) { ox[i] = (int16_t)(r[i + 1] - r[i - 1]); oy[i] = (int16_t)(dn[i] - up[i]); }
        }
        return;
    }
    int xc[FW_MAX], xp[FW_MAX], xm[FW_MAX];  /* a column clamped, and its clamped neighbours */
    for (int i = 0; i < ww; ++i) {
        xc[i] = clampi(X0 + i, 0, w - 1);
        xp[i] = xc[i] + 1 < w ? xc[i] + 1 : w - 1; xm[i] = xc[i] > 0 ? xc[i] - 1 : 0;
    }
    for (int j = 0; j < wh; ++j) {
        int yc = clampi(Y0 + j, 0, h - 1);
        const uint8_t *r = s + (size_t)yc * w, *dn = s + (size_t)(yc + 1 < h ? yc + 1 : h - 1) * w,
                      *up = s + (size_t)(yc > 0 ? yc - 1 : 0) * w;
        for (int i = 0; i < ww; ++i) {
            gx[j * ww + i] = (int16_t)(r[xp[i]] - r[xm[i]]);
            gy[j * ww + i] = (int16_t)(dn[xc[i]] - up[xc[i]]);
        }
    }
}

/* feature_window for ww <= 16 into rows of stride 16 (the columns from ww on are unused):
   with vectors one 16-lane row each, which AVX2 does in one instruction per tap. Interior
   windows read up to 17 - ww bytes past their rows' ends: the level buffer's pad keeps
   that in bounds on the last row. */
static void feature_window16(const uint8_t *s, int h, int w, int X0, int Y0, int ww, int wh,
                             int16_t *restrict gx, int16_t *restrict gy) {
#ifdef HAVE_VECTOR_EXT
    if (X0 >= 1 && X0 + ww < w && Y0 >= 1 && Y0 + wh < h) {
        for (int j = 0; j < wh; ++j) {
            const uint8_t *r = s + (size_t)(Y0 + j) * w + X0;
            v16i16 a, b, c, d;
            load16_u8(&a, r + 1); load16_u8(&b, r - 1); load16_u8(&c, r + w); load16_u8(&d, r - w);
            a -= b; c -= d;
            memcpy(gx + 16 * j, &a, 32); memcpy(gy + 16 * j, &c, 32);
        }
        return;
    }
#endif
    feature_window(s, h, w, X0, Y0, 16, wh, gx, gy);
}

/* The default 3x3 patch of reference.feature_costs on the local feature windows (stride
   cs, each row readable 4 lanes wide): per patch row 8 int16 lanes {Ex[0..3], Ey[0..3]},
   lanes 3 and 7 zero in the template t3 and masked in the window, rows 0 and 1 in one
   16-lane vector. The squares (|d| <= 510) are summed by a plain int16 loop, which
   compilers turn into multiply-add-pairs (pmaddwd, NEON smlal): int32, no widening step.
   GCC/Clang vector extensions, so SSE, AVX2 and NEON builds all use vectors and give the
   same sums; other compilers take the scalar loop. */
static ALWAYS_INLINE int32_t patch_cost3(const int16_t *cx, const int16_t *cy, int cs,
                                         const int16_t *t3) {
#ifdef HAVE_VECTOR_EXT
    const v16i16 keep01 = {-1, -1, -1, 0, -1, -1, -1, 0, -1, -1, -1, 0, -1, -1, -1, 0};
    const v8i16 keep2 = {-1, -1, -1, 0, -1, -1, -1, 0};
    uint64_t x0, y0, x1, y1, x2, y2;
    memcpy(&x0, cx, 8); memcpy(&y0, cy, 8);
    memcpy(&x1, cx + cs, 8); memcpy(&y1, cy + cs, 8);
    memcpy(&x2, cx + 2 * cs, 8); memcpy(&y2, cy + 2 * cs, 8);
    v16i16 t01; v8i16 t2;
    memcpy(&t01, t3, 32); memcpy(&t2, t3 + 16, 16);
    v4u64 q01 = {x0, y0, x1, y1};
    v2u64 q2 = {x2, y2};
    v16i16 d01 = t01 - ((v16i16)q01 & keep01);
    v8i16 d2 = t2 - ((v8i16)q2 & keep2);
    int16_t d[24];
    memcpy(d, &d01, 32); memcpy(d + 16, &d2, 16);
    int32_t acc = 0;
    for (int k = 0; k < 24; ++k) acc += d[k] * d[k];
    return acc;
#else
    int32_t acc = 0;
    for (int j = 0; j < 3; ++j)
        for (int i = 0; i < 3; ++i) {
            int32_t d = t3[8 * j + i] - cx[j * cs + i], e = t3[8 * j + 4 + i] - cy[j * cs + i];
            acc += d * d + e * e;
        }
    return acc;
#endif
}

/* one term of reference.feature_costs: SSD of gradient features over the patch whose
   top-left is at cx, cy in the local windows of curr (stride cs); the template f0x, f0y
   has stride fs (t3: its 3x3 layout for patch_cost3) */
static int32_t patch_cost(const int16_t *cx, const int16_t *cy, int cs, int side,
                          const int16_t *f0x, const int16_t *f0y, int fs, const int16_t *t3) {
    if (side == 3) return patch_cost3(cx, cy, cs, t3);
    int32_t acc = 0;
    for (int j = 0; j < side; ++j) {
        const int16_t *gx = cx + j * cs, *gy = cy + j * cs;
        const int16_t *ax = f0x + j * fs, *ay = f0y + j * fs;
        for (int i = 0; i < side; ++i) {
            int32_t dx = ax[i] - gx[i], dy = ay[i] - gy[i];
            acc += dx * dx + dy * dy;
        }
    }
    return acc;
}

/* reference.parabola_q8 */
static int32_t parabola_q8(int64_t cm, int64_t c0, int64_t cp) {
    int64_t den = cm - 2 * c0 + cp;
    if (den <= 0 || c0 == 0) return 0;
    int64_t off = div_round(128 * (cm - cp), den);
    return (int32_t)(off < -128 ? -128 : (off > 128 ? 128 : off));
}

typedef struct { int64_t det, trace, resid; } refine_out_t;

/* The window of reference.refine: sums of gx e, gy e (int32: <= 225 * 255 * 4080) and
   e^2 with e the Q4 residual of the bilinear sample. The sample is separable, x then y
   (exactly the four-weight sum: the products distribute), so each image row is
   interpolated once for the two window rows it serves (lk_rows, or lk_rows_clamped on a
   frame's border), into hr: Q8 grey, a ax + b fx <= 255 (ax + fx) = 255 * 256, so uint16
   holds it exactly. The residual loops run flat over the window in int16 x int16 ->
   int32 products, which compilers turn into multiply-add vector instructions. e^2 sums in
   int32 up to 11x11 (121 * 4080^2 < 2^31), else int64. */
#define HR_MAX ((WIN_SIDE_MAX + 1) * WIN_SIDE_MAX + 16)

/* the x pass on the side + 1 rows from base, whose window lies inside the frame */
static ALWAYS_INLINE void lk_rows(const uint8_t *base, int w, const int side, int32_t fx, uint16_t *hr) {
    const int32_t ax = 256 - fx;
#ifdef HAVE_VECTOR_EXT
    /* a window row in one or two 8-lane u16 halves (side <= 15), stored at its place in
       the flat layout: lanes past side are overwritten by the next row (the last row's are
       never read). It reads up to 17 bytes of the image row: the level buffer's pad keeps
       that in bounds. */
    const uint16_t a16 = (uint16_t)ax, f16 = (uint16_t)fx;
    const v8u16 vax = {a16, a16, a16, a16, a16, a16, a16, a16};
    const v8u16 vfx = {f16, f16, f16, f16, f16, f16, f16, f16};
    for (int j = 0; j <= side; ++j) {
        const uint8_t *ra = base + (size_t)j * w;
        v8u16 lo = (v8u16)load8_u8(ra) * vax + (v8u16)load8_u8(ra + 1) * vfx;
        memcpy(hr + j * side, &lo, 16);
        if (side > 8) {
            v8u16 hi = (v8u16)load8_u8(ra + 8) * vax + (v8u16)load8_u8(ra + 9) * vfx;
            memcpy(hr + j * side + 8, &hi, 16);
        }
    }
#else
    for (int j = 0; j <= side; ++j) {
        const uint8_t *restrict ra = base + (size_t)j * w;
        uint16_t *restrict h = hr + j * side;
        for (int i = 0; i < side; ++i) h[i] = (uint16_t)(ra[i] * ax + ra[i + 1] * fx);
    }
#endif
}

/* the same at coordinates clamped into the frame (window top-left x0, y0), each row and
   column clamped once */
static void lk_rows_clamped(const uint8_t *s, int h, int w, int x0, int y0, int side, int32_t fx,
                            uint16_t *hr) {
    const int32_t ax = 256 - fx;
    int xa[WIN_SIDE_MAX], xb[WIN_SIDE_MAX];
    for (int i = 0; i < side; ++i) { xa[i] = clampi(x0 + i, 0, w - 1); xb[i] = clampi(x0 + i + 1, 0, w - 1); }
    for (int j = 0; j <= side; ++j) {
        const uint8_t *ra = s + (size_t)clampi(y0 + j, 0, h - 1) * w;
        for (int i = 0; i < side; ++i) hr[j * side + i] = (uint16_t)(ra[xa[i]] * ax + ra[xb[i]] * fx);
    }
}

static ALWAYS_INLINE void lk_residual(const uint16_t *hr, const int side, const int16_t *t, const int16_t *gx,
                                      const int16_t *gy, int32_t fy, int32_t *acc, int64_t *resid) {
    int16_t e[WIN_MAX];
    const int n = side * side;
    /* e = ((a (256 - fy) + b fy + 2048) >> 12) - t for a, b = hr[k], hr[k + side], in 16-bit
       lanes: with a fy = 256 ph + pl and b fy = 256 qh + ql that is
       (a - ph + qh + ((ql - pl + 2048) >> 8)) >> 4 - t, where the sum before the shift is
       the true (a (256 - fy) + b fy + 2048) >> 8 in [0, 65288] (so exact modulo 2^16) and
       ql - pl + 2048 in [1793, 2303]; ph, qh are high halves of 16 x 16 products
       (pmulhuw, NEON umull), instead of 32-bit multiplies */
    const uint16_t f16 = (uint16_t)fy, f8 = (uint16_t)(fy << 8);
    for (int k = 0; k < n; ++k) {
        uint16_t a = hr[k], b = hr[k + side];
        uint16_t ph = (uint16_t)(((uint32_t)a * f8) >> 16), qh = (uint16_t)(((uint32_t)b * f8) >> 16);
        uint16_t pl = (uint16_t)(a * f16) & 255, ql = (uint16_t)(b * f16) & 255;
        uint16_t x8 = (uint16_t)(a - ph + qh + (uint16_t)(ql + 2048 - pl) / 256);
        e[k] = (int16_t)((x8 >> 4) - t[k]);
    }
    int32_t bx = 0, by = 0;
    for (int k = 0; k < n; ++k) bx += gx[k] * e[k];
    for (int k = 0; k < n; ++k) by += gy[k] * e[k];
    if (side <= 11) {
        int32_t r = 0;
        for (int k = 0; k < n; ++k) r += e[k] * e[k];
        *resid = r;
    } else {
        int64_t r = 0;
        for (int k = 0; k < n; ++k) r += e[k] * e[k];
        *resid = r;
    }
    acc[0] = bx; acc[1] = by;
}


/* reference.refine; side = 2r + 1 is a compile-time constant in the specialised copies
   below, so the window loops unroll and vectorise. gx, gy: prev's features on the window
   (feature_window at x - r, y - r; track_level makes them, its template is inside). */
static ALWAYS_INLINE void refine_body(const level_t *L, int x, int y, int32_t *du, int32_t *dv,
                                      const int r, int iters, const int16_t *gx, const int16_t *gy,
                                      refine_out_t *ro) {
    const int w = L->w, h = L->h, side = 2 * r + 1, wn = side * side;
    int16_t t[WIN_MAX];  /* T in Q4 grey <= 4080; g <= 255 */
    if (x - r >= 0 && x + r < w && y - r >= 0 && y + r < h) {
        for (int j = 0; j < side; ++j) {
            const uint8_t *restrict sr = L->s0 + (size_t)(y - r + j) * w + (x - r);
            int16_t *restrict tk = t + j * side;
            for (int i = 0; i < side; ++i) tk[i] = (int16_t)(sr[i] << 4);
        }
    } else {
        int xc[WIN_SIDE_MAX];
        for (int i = 0; i < side; ++i) xc[i] = clampi(x - r + i, 0, w - 1);
        for (int j = 0; j < side; ++j) {
            const uint8_t *sr = L->s0 + (size_t)clampi(y - r + j, 0, h - 1) * w;
            for (int i = 0; i < side; ++i) t[j * side + i] = (int16_t)(sr[xc[i]] << 4);
        }
    }
    int32_t s11 = 0, s12 = 0, s22 = 0;  /* <= 225 * 255^2: fits int32 */
    for (int k = 0; k < wn; ++k) s11 += gx[k] * gx[k];
    for (int k = 0; k < wn; ++k) s12 += gx[k] * gy[k];
    for (int k = 0; k < wn; ++k) s22 += gy[k] * gy[k];
    int64_t a11 = s11, a12 = s12, a22 = s22;
    int64_t det = a11 * a22 - a12 * a12, resid = 0;
    int n_eval = iters > 1 ? iters : 1;
    for (int it = 0; it < n_eval; ++it) {
        int32_t ix = floor_div256(*du), iy = floor_div256(*dv);
        int32_t fx = *du - ix * 256, fy = *dv - iy * 256;
        int x0 = x - r + ix, y0 = y - r + iy;
        uint16_t hr[HR_MAX];
        if (x0 >= 0 && x0 + side < w && y0 >= 0 && y0 + side < h)
            lk_rows(L->s1 + (size_t)y0 * w + x0, w, side, fx, hr);
        else
            lk_rows_clamped(L->s1, h, w, x0, y0, side, fx, hr);
        int32_t acc[2];
        lk_residual(hr, side, t, gx, gy, fy, acc, &resid);
        int64_t bx = acc[0], by = acc[1];
        if (it < iters && det > 0) {
            int64_t su = -div_round(32 * (a22 * bx - a12 * by), det);
            int64_t sv = -div_round(32 * (a11 * by - a12 * bx), det);
            *du += (int32_t)(su < -MAX_STEP_Q8 ? -MAX_STEP_Q8 : (su > MAX_STEP_Q8 ? MAX_STEP_Q8 : su));
            *dv += (int32_t)(sv < -MAX_STEP_Q8 ? -MAX_STEP_Q8 : (sv > MAX_STEP_Q8 ? MAX_STEP_Q8 : sv));
        }
    }
    ro->det = det; ro->trace = a11 + a22; ro->resid = resid;
}

static void refine(const level_t *L, int x, int y, int32_t *du, int32_t *dv, int r, int iters,
                   const int16_t *gx, const int16_t *gy, refine_out_t *ro) {
    if (r == 4) refine_body(L, x, y, du, dv, 4, iters, gx, gy, ro);       /* the default 9x9 */
    else if (r == 3) refine_body(L, x, y, du, dv, 3, iters, gx, gy, ro);  /* the 7x7 variant */
    else refine_body(L, x, y, du, dv, r, iters, gx, gy, ro);
}

/* One level of reference.track for one point: candidates (eq. 4), best, parabola, refine. */
static void track_level(const level_t *L, int x, int y, const params_t *p, int iters,
                        int32_t *du, int32_t *dv, int *n_cand, int *n_eval, refine_out_t *ro) {
    const int n = p->search_radius, ge = 2 * n + 3, pr = p->patch_radius, side = 2 * pr + 1;
    const int w = L->w, h = L->h;
    int32_t iu0 = floor_div256(*du + 128), iv0 = floor_div256(*dv + 128);
    size_t o0 = (size_t)y * w + x;
    int32_t fx = ex_at(L->s0, w, x, y), fy = ey_at(L->s0, h, w, x, y);
    int32_t et = 2 * ((int32_t)L->s1[(size_t)clampi(y + iv0, 0, h - 1) * w + clampi(x + iu0, 0, w - 1)]
                      - (int32_t)L->s0[o0]);
    uint8_t mask[GE_MAX * GE_MAX + 1];  /* the candidates; the last byte: a sink for unused lanes */
    /* the candidates as v << 6 | u (ge <= 33): decoding them needs no division by ge; one
       spare entry, which a lane that adds nothing may write */
    int16_t list[2 * (2 * MAX_SEARCH_RADIUS + 1) + 1];
    memset(mask, 0, (size_t)ge * ge);
    /* rows: c(u) = fx u + base_l along u (base_l = fy l + et); columns: c(v) = fy v + base_l
       along v. A linear c changes sign at most once; its place m is the first index whose
       c(m), c(m - 1) differ in sign (c >= 0 versus c < 0). */
    int count = 0;
    for (int pass = 0; pass < 2; ++pass) {
        int32_t slope = pass == 0 ? fx : fy, cross = pass == 0 ? fy : fx;
        if (slope == 0) continue;
#ifdef HAVE_VECTOR_EXT
        /* 8 lines at once in int16 lanes (|c| <= 255 (2N + 8) + 511 < 2^15 for N <= 15, the
           unused lanes of the last chunk included), no division:
           m is -n - 1 plus the number of indices in [-n - 1, n + 1] before the change, which
           with the slope's sign folded in are those with a u + b < 0, a = |slope| (c < 0
           for a rising c, -c - 1 < 0, i.e. c >= 0, for a falling one) */
        const int16_t a = (int16_t)absi(slope), sl = (int16_t)slope;
        const v8i16 lane = {0, 1, 2, 3, 4, 5, 6, 7};
        for (int l0 = -n; l0 <= n; l0 += 8) {
            v8i16 l = lane + (int16_t)l0, base = l * (int16_t)cross + (int16_t)et;
            v8i16 c = (slope > 0 ? base : -base - 1) - (int16_t)(a * (n + 1)), before = {0};
            for (int u = -n - 1; u <= n + 1; ++u, c += a) before -= c < 0;  /* c = a u + b */
            v8i16 m = before - (int16_t)(n + 1), cm = m * sl + base, cp = cm - sl;
            v8i16 sm = cm >> 15, sp = cp >> 15;
            v8i16 pick = m + (((cm ^ sm) - sm) > ((cp ^ sp) - sp));  /* m - 1 if |c(m)| > |c(m - 1)| */
            v8i16 lo = (v8i16){0} - (int16_t)n, hi = (v8i16){0} + (int16_t)n;
            v8i16 under = pick < lo, over = pick > hi;
            pick = (pick & ~(under | over)) | (lo & under) | (hi & over);
            v8i16 gu = pass == 0 ? pick : l, gv = pass == 0 ? l : pick;  /* grid u, v - n - 1 */
            gu += (int16_t)(n + 1); gv += (int16_t)(n + 1);
            v8i16 uv = (gv << 6) | gu;
            v8i16 ok = (before >= 1) & (before <= (int16_t)(2 * n + 2)) & (l <= (int16_t)n);
            for (int i = 0; i < 8; ++i) {  /* no branch on the data: lanes mispredict */
                int kk = ok[i] ? gv[i] * ge + gu[i] : GE_MAX * GE_MAX;
                list[count] = uv[i];
                count += ok[i] & !mask[kk];
                mask[kk] = 1;
            }
        }
#else
        /* one floor division per line instead of a scan */
        for (int l = -n; l <= n; ++l) {
            int32_t base = cross * l + et;
            int32_t m = slope > 0 ? -floordiv(base, slope) : floordiv(base, -slope) + 1;
            if (m < -n || m > n + 1) continue;
            int32_t cm = slope * m + base, cp = cm - slope;
            int pick = clampi(absi(cm) <= absi(cp) ? m : m - 1, -n, n);
            int gu = (pass == 0 ? pick : l) + n + 1, gv = (pass == 0 ? l : pick) + n + 1, k = gv * ge + gu;
            if (!mask[k]) list[count++] = (int16_t)(gv << 6 | gu);
            mask[k] = 1;
        }
#endif
    }
    if (count == 0) {
        int bestc = -1, bi = 0;
        for (int v = -n; v <= n; ++v)
            for (int u = -n; u <= n; ++u) {
                int c = absi(fx * u + fy * v + et);
                if (bestc < 0 || c < bestc) { bestc = c; bi = (v + n + 1) * ge + u + n + 1; }
            }
        mask[bi] = 1; list[0] = (int16_t)((bi / ge) << 6 | bi % ge); count = 1;
    }
    /* prev's features on the refinement window (refine reads them), and the template:
       prev's features on the patch (f0x, f0y, row stride fs), a part of that window unless
       the patch is the larger */
    const int rr = p->refine_radius, rs = 2 * rr + 1;
    int16_t gx[WIN_MAX], gy[WIN_MAX];
    feature_window(L->s0, h, w, x - rr, y - rr, rs, rs, gx, gy);
    int16_t f0xb[PATCH_MAX], f0yb[PATCH_MAX], t3[24] = {0};
    const int16_t *f0x = gx + (rr - pr) * (rs + 1), *f0y = gy + (rr - pr) * (rs + 1);
    int fs = rs;
    if (pr > rr) {
        feature_window(L->s0, h, w, x - pr, y - pr, side, side, f0xb, f0yb);
        f0x = f0xb; f0y = f0yb; fs = side;
    }
    if (side == 3)
        for (int j = 0; j < 3; ++j)
            for (int i = 0; i < 3; ++i) { t3[8 * j + i] = f0x[fs * j + i]; t3[8 * j + 4 + i] = f0y[fs * j + i]; }
    /* curr's features on every position the extended grid's patches cover, one spare
       column so 3x3 rows read 4 lanes */
    int cs = ge + side;  /* (ge - 1) + side columns are read, plus the spare */
    int16_t c1x[(GE_MAX + 2 * MAX_PATCH_RADIUS + 1) * (GE_MAX + 2 * MAX_PATCH_RADIUS)];
    int16_t c1y[(GE_MAX + 2 * MAX_PATCH_RADIUS + 1) * (GE_MAX + 2 * MAX_PATCH_RADIUS)];
    const int X1 = x + iu0 - n - 1 - pr, Y1 = y + iv0 - n - 1 - pr, h1 = ge + side - 1;
    if (cs <= 16) {  /* the default: one 16-lane row each */
        feature_window16(L->s1, h, w, X1, Y1, cs, h1, c1x, c1y);
        cs = 16;
    } else {
        feature_window(L->s1, h, w, X1, Y1, cs, h1, c1x, c1y);
    }
    int32_t cost[GE_MAX * GE_MAX];
    /* the least cost, the first in raster order (the least k) on ties */
    int32_t bestcost = INT32_MAX; int bk = GE_MAX * GE_MAX, bu = 0, bv = 0;
    for (int c = 0; c < count; ++c) {
        int u = list[c] & 63, v = list[c] >> 6, k = v * ge + u;
        cost[k] = patch_cost(c1x + v * cs + u, c1y + v * cs + u, cs, side, f0x, f0y, fs, t3);
        if (cost[k] < bestcost || (cost[k] == bestcost && k < bk)) { bestcost = cost[k]; bk = k; bu = u; bv = v; }
    }
    int extra = 0;
    static const int nb[4][2] = {{-1, 0}, {1, 0}, {0, -1}, {0, 1}};
    for (int q = 0; q < 4; ++q) {
        int uu = bu + nb[q][0], vv = bv + nb[q][1], k = vv * ge + uu;
        if (!mask[k]) {
            cost[k] = patch_cost(c1x + vv * cs + uu, c1y + vv * cs + uu, cs, side, f0x, f0y, fs, t3);
            ++extra;
        }
    }
    int32_t c0 = cost[bv * ge + bu];
    int32_t offu = parabola_q8(cost[bv * ge + bu - 1], c0, cost[bv * ge + bu + 1]);
    int32_t offv = parabola_q8(cost[(bv - 1) * ge + bu], c0, cost[(bv + 1) * ge + bu]);
    *n_cand = count; *n_eval = count + extra;
    *du = (iu0 + bu - 1 - n) * 256 + offu;
    *dv = (iv0 + bv - 1 - n) * 256 + offv;
    refine(L, x, y, du, dv, rr, iters, gx, gy, ro);
}

/* reference.quality_of */
static int32_t quality_of(const refine_out_t *ro, int r) {
    int64_t win = (int64_t)(2 * r + 1) * (2 * r + 1);
    int64_t strength = ro->det > 0 ? ro->det / (ro->trace + 1) : 0;
    return (int32_t)(strength / (1 + ro->resid / (win * 256)));
}

typedef struct { int32_t *x, *y, *u, *v, *q, *cand, *eval; } outs_t;

/* reference.track's prediction for a point at (x, y) of a level: twice the median vector
   of its cell in the coarser grid (gu NULL: none, zero) */
static inline void predict(const int32_t *gu, const int32_t *gv, int pny, int pnx, int G, int x, int y,
                           int32_t *du, int32_t *dv) {
    *du = 0; *dv = 0;
    if (!gu) return;
    int py = clampi((y >> 1) / G, 0, pny - 1), px = clampi((x >> 1) / G, 0, pnx - 1);
    *du = 2 * gu[py * pnx + px]; *dv = 2 * gv[py * pnx + px];
}


/* reference.median3x3: 3x3 median with replicated border */
static void median3x3(const int32_t *a, int h, int w, int32_t *out) {
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            int32_t s[9]; int n = 0;
            for (int j = -1; j <= 1; ++j)
                for (int i = -1; i <= 1; ++i) s[n++] = a[clampi(y + j, 0, h - 1) * w + clampi(x + i, 0, w - 1)];
            /* median of 9 by the classic 19-exchange network (Paeth/Devillard): branch-free */
            static const unsigned char net[19][2] = {
                {1, 2}, {4, 5}, {7, 8}, {0, 1}, {3, 4}, {6, 7}, {1, 2}, {4, 5}, {7, 8}, {0, 3},
                {5, 8}, {4, 7}, {3, 6}, {1, 4}, {2, 5}, {4, 7}, {4, 2}, {6, 4}, {4, 2}};
            for (int q = 0; q < 19; ++q) {
                int32_t lo = s[net[q][0]], hi = s[net[q][1]];
                s[net[q][0]] = lo < hi ? lo : hi; s[net[q][1]] = lo < hi ? hi : lo;
            }
            out[y * w + x] = s[4];
        }
}


/* reference.compute; returns the number of points or -1 on allocation failure */
KERNEL_ENTRY static int flow_compute(const uint8_t *prev, const uint8_t *curr, int h, int w,
                        const params_t *p, const int32_t *pts, int npts, int cap, outs_t *o) {
    int nl = levels_used(h, w, p->levels);
    level_t lv[MAX_LEVELS];
    size_t total = 0;
    for (int k = 0; k < nl; ++k) total += (size_t)(h >> k) * (w >> k);
    /* the coarse grids (reference.grid_cell_size_px) */
    int G = p->grid_cell_px;
    if (G <= 0) {
        int q = p->max_points / 4;
        int64_t c = isqrt64(((int64_t)(h >> 1) * (w >> 1)) / (q > 1 ? q : 1));
        G = c < 4 ? 4 : (int)c;
    }
    int gny[MAX_LEVELS], gnx[MAX_LEVELS];
    size_t gcells = 0;
    for (int k = 1; k < nl; ++k) {
        gny[k] = ((h >> k) + G - 1) / G; gnx[k] = ((w >> k) + G - 1) / G;
        gcells += (size_t)gny[k] * gnx[k];
    }
    /* per level: s0, s1 (u8), then a zeroed pad: the Gauss-Newton rows read up to 16
       bytes past a window row (lanes nobody uses). Scratch: seven RING_ROW(w) uint16
       (smooth_level's ring and line, then the cell maxima's). Per coarse cell: u, v, mu,
       mv (int32) and its strength (int16); the cells' strongest pixels go to mu, mv, which
       are scratch until the median needs them. */
    uint8_t *u8buf = malloc(2 * total + 64);
    uint16_t *tmp = malloc(7 * RING_ROW(w) * sizeof(uint16_t));
    int32_t *gbuf = malloc(gcells * (4 * sizeof(int32_t) + sizeof(int16_t)) + 1);
    if (!u8buf || !tmp || !gbuf) { free(u8buf); free(tmp); free(gbuf); return -1; }
    memset(u8buf + 2 * total, 0, 64);
    cellmax_t sel, grid[MAX_LEVELS];
    int32_t *gu[MAX_LEVELS];
    int16_t *gbm = (int16_t *)(gbuf + 4 * gcells);
    for (int k = 1, off = 0; k < nl; ++k) {
        int nc = gny[k] * gnx[k];
        gu[k] = gbuf + 4 * (size_t)off;
        cellmax_init(&grid[k], w >> k, 0, w >> k, 0, h >> k, G, tmp + 4 * RING_ROW(w), gbm + off,
                     gu[k] + 2 * nc, gu[k] + 3 * nc);
        off += nc;
    }
    int sel_state = 1;  /* select_begin's result; 1: the caller's points, or no interior */
    if (!pts) {
        int margin = (p->patch_radius > p->refine_radius ? p->patch_radius : p->refine_radius) + 1;
        sel_state = select_begin(&sel, h, w, p, margin, tmp + 4 * RING_ROW(w));
        if (sel_state < 0) { free(u8buf); free(tmp); free(gbuf); return -1; }
    }
    size_t off = 0;
    for (int k = 0; k < nl; ++k) {
        int hk = h >> k, wk = w >> k;
        size_t sz = (size_t)hk * wk;
        level_t *L = &lv[k];
        L->h = hk; L->w = wk;
        L->s0 = u8buf + 2 * off; L->s1 = L->s0 + sz;
        /* prev's smoothing feeds the level's cells: the selection at 0, the grid above */
        cellmax_t *cmx = k ? &grid[k] : (sel_state == 0 ? &sel : NULL);
        if (k == 0) {
            smooth_level(prev, 0, hk, wk, L->s0, tmp, cmx);
            smooth_level(curr, 0, hk, wk, L->s1, tmp, NULL);
        } else {
            smooth_level(lv[k - 1].s0, lv[k - 1].w, hk, wk, L->s0, tmp, cmx);
            smooth_level(lv[k - 1].s1, lv[k - 1].w, hk, wk, L->s1, tmp, NULL);
        }
        off += sz;
    }
    int np = 0;
    if (pts) {
        np = npts;
        for (int i = 0; i < np; ++i) { o->x[i] = pts[2 * i]; o->y[i] = pts[2 * i + 1]; }
    } else if (sel_state == 0) {
        np = select_end(&sel, p, o->x, o->y, cap);
    }
    /* coarse levels: one point per grid cell, median-filtered (reference.track) */
    const int32_t *grid_u = NULL, *grid_v = NULL;
    int pny = 0, pnx = 0;  /* the coarser grid's shape */
    int coarse_iters = p->refine_iters < p->coarse_refine_iters ? p->refine_iters : p->coarse_refine_iters;
    for (int k = nl - 1; k >= 1; --k) {
        const level_t *L = &lv[k];
        int ny = gny[k], nx = gnx[k], nc = ny * nx;
        int32_t *u = gu[k], *v = u + nc, *mu = u + 2 * nc, *mv = u + 3 * nc;
        const int32_t *gbx = mu, *gby = mv;
        for (int c = 0; c < nc; ++c) {
            int bx = gbx[c], by = gby[c];
            int32_t du, dv;
            predict(grid_u, grid_v, pny, pnx, G, bx, by, &du, &dv);
            int nc_, ne_; refine_out_t ro;
            track_level(L, bx, by, p, coarse_iters, &du, &dv, &nc_, &ne_, &ro);
            u[c] = du; v[c] = dv;
        }
        median3x3(u, ny, nx, mu);
        median3x3(v, ny, nx, mv);
        grid_u = mu; grid_v = mv; pny = ny; pnx = nx;
    }
    for (int i = 0; i < np; ++i) {
        int32_t du, dv;
        int nc = 0, ne = 0;
        refine_out_t ro = {0, 0, 0};
        predict(grid_u, grid_v, pny, pnx, G, o->x[i], o->y[i], &du, &dv);
        track_level(&lv[0], o->x[i], o->y[i], p, p->refine_iters, &du, &dv, &nc, &ne, &ro);
        o->u[i] = du; o->v[i] = dv; o->q[i] = quality_of(&ro, p->refine_radius);
        o->cand[i] = nc; o->eval[i] = ne;
    }
    free(gbuf); free(u8buf); free(tmp);
    return np;
}

/* eq. 2's cost at (cx, cy): SSD of grey levels over the patch (coordinates clamped into
   the frame unless the whole search window is inside) */
static ALWAYS_INLINE int32_t ssd_at(const uint8_t *s1, int h, int w, const int32_t *patch, int side,
                                    int pr, int cx, int cy, int inside) {
    int32_t acc = 0;
    for (int j = 0; j < side; ++j) {
        if (inside) {
            const uint8_t *row = s1 + (size_t)(cy - pr + j) * w + cx - pr;
            for (int q = 0; q < side; ++q) { int32_t d = patch[j * side + q] - row[q]; acc += d * d; }
        } else {
            int yy = clampi(cy - pr + j, 0, h - 1);
            for (int q = 0; q < side; ++q) {
                int32_t d = patch[j * side + q] - s1[(size_t)yy * w + clampi(cx - pr + q, 0, w - 1)];
                acc += d * d;
            }
        }
    }
    return acc;
}

/* robotapp.flow.fullsearch.fullsearch_reference: eq. 2 over all (2R+1)^2 displacements */
KERNEL_ENTRY static int fullsearch(const uint8_t *prev, const uint8_t *curr, int h, int w, int R, int pr,
                      const int32_t *pts, int np, int32_t *ou, int32_t *ov) {
    uint8_t *s = malloc(2 * (size_t)h * w);
    uint16_t *tmp = malloc(4 * RING_ROW(w) * sizeof(uint16_t));
    int ge = 2 * R + 3, side = 2 * pr + 1;
    int32_t *cost = malloc((size_t)ge * ge * sizeof(int32_t));
    if (!s || !tmp || !cost) { free(s); free(tmp); free(cost); return -1; }
    uint8_t *s0 = s, *s1 = s + (size_t)h * w;
    smooth_u8(prev, h, w, s0, tmp);
    smooth_u8(curr, h, w, s1, tmp);
    int32_t patch[PATCH_MAX];
    for (int i = 0; i < np; ++i) {
        int x = pts[2 * i], y = pts[2 * i + 1];
        for (int j = 0; j < side; ++j)
            for (int q = 0; q < side; ++q)
                patch[j * side + q] = s0[(size_t)clampi(y - pr + j, 0, h - 1) * w + clampi(x - pr + q, 0, w - 1)];
        int inside = x - R - 1 - pr >= 0 && x + R + 1 + pr < w && y - R - 1 - pr >= 0 && y + R + 1 + pr < h;
        /* eq. 2 over the (2R+1)^2 displacements; the ring around them only where the
           parabola of the best needs it */
        for (int v = 1; v <= 2 * R + 1; ++v)
            for (int u = 1; u <= 2 * R + 1; ++u)
                cost[v * ge + u] = ssd_at(s1, h, w, patch, side, pr, x + u - R - 1, y + v - R - 1, inside);
        int32_t best = -1; int bu = 1, bv = 1;
        for (int v = 1; v <= 2 * R + 1; ++v)
            for (int u = 1; u <= 2 * R + 1; ++u)
                if (best < 0 || cost[v * ge + u] < best) { best = cost[v * ge + u]; bu = u; bv = v; }
        if (bu == 1) cost[bv * ge] = ssd_at(s1, h, w, patch, side, pr, x - R - 1, y + bv - R - 1, inside);
        if (bu == 2 * R + 1) cost[bv * ge + ge - 1] = ssd_at(s1, h, w, patch, side, pr, x + R + 1, y + bv - R - 1, inside);
        if (bv == 1) cost[bu] = ssd_at(s1, h, w, patch, side, pr, x + bu - R - 1, y - R - 1, inside);
        if (bv == 2 * R + 1) cost[(ge - 1) * ge + bu] = ssd_at(s1, h, w, patch, side, pr, x + bu - R - 1, y + R + 1, inside);
        ou[i] = (bu - 1 - R) * 256 + parabola_q8(cost[bv * ge + bu - 1], best, cost[bv * ge + bu + 1]);
        ov[i] = (bv - 1 - R) * 256 + parabola_q8(cost[(bv - 1) * ge + bu], best, cost[(bv + 1) * ge + bu]);
    }
    free(s); free(tmp); free(cost);
    return np;
}

static int check_len(Py_buffer *b, Py_ssize_t need, const char *name) {
    if (b->len < need) {
        PyErr_Format(PyExc_ValueError, "%s: buffer of %zd bytes, need %zd", name, b->len, need);
        return 0;
    }
    return 1;
}

static PyObject *py_compute(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer prev, curr, bx, by, bu, bv, bq, bc, be, bp = {0};
    int h, w;
    params_t p;
    PyObject *pts_obj;
    if (!PyArg_ParseTuple(args, "y*y*ii(iiiiiiiiii)Ow*w*w*w*w*w*w*", &prev, &curr, &h, &w,
                          &p.search_radius, &p.patch_radius, &p.levels, &p.min_gradient,
                          &p.max_points, &p.cell_px, &p.refine_radius, &p.refine_iters, &p.grid_cell_px, &p.coarse_refine_iters,
                          &pts_obj, &bx, &by, &bu, &bv, &bq, &bc, &be))
        return NULL;
    PyObject *res = NULL;
    Py_buffer *all[] = {&prev, &curr, &bx, &by, &bu, &bv, &bq, &bc, &be};
    int have_pts = pts_obj != Py_None;
    if (have_pts && PyObject_GetBuffer(pts_obj, &bp, PyBUF_SIMPLE) < 0) goto done;
    {
        int npts = have_pts ? (int)(bp.len / 8) : 0;
        int cap = have_pts ? npts : p.max_points;
        Py_ssize_t need = (Py_ssize_t)cap * 4;
        if (p.search_radius < 1 || p.search_radius > MAX_SEARCH_RADIUS || p.patch_radius < 0 ||
            p.patch_radius > MAX_PATCH_RADIUS || p.refine_radius < 1 ||
            p.refine_radius > MAX_REFINE_RADIUS || p.levels < 1 || p.levels > MAX_LEVELS ||
            p.max_points < 1 || h < 1 || w < 1 || h > MAX_SIDE_PX || w > MAX_SIDE_PX || p.refine_iters < 0 || p.grid_cell_px < 0 ||
            p.coarse_refine_iters < 0) {
            PyErr_SetString(PyExc_ValueError, "parameters out of range");
            goto done;
        }
        if (!check_len(&prev, (Py_ssize_t)h * w, "prev") || !check_len(&curr, (Py_ssize_t)h * w, "curr") ||
            !check_len(&bx, need, "x") || !check_len(&by, need, "y") || !check_len(&bu, need, "u") ||
            !check_len(&bv, need, "v") || !check_len(&bq, need, "quality") ||
            !check_len(&bc, need, "candidates") || !check_len(&be, need, "evaluations"))
            goto done;
        if (have_pts) {  /* the kernel indexes the frames with these: check them here too */
            const int32_t *q = bp.buf;
            for (int i = 0; i < npts; ++i)
                if (q[2 * i] < 0 || q[2 * i] >= w || q[2 * i + 1] < 0 || q[2 * i + 1] >= h) {
                    PyErr_Format(PyExc_ValueError, "point %d (%d, %d) outside the %dx%d frame",
                                 i, q[2 * i], q[2 * i + 1], w, h);
                    goto done;
                }
        }
        outs_t o = {bx.buf, by.buf, bu.buf, bv.buf, bq.buf, bc.buf, be.buf};
        int n;
        Py_BEGIN_ALLOW_THREADS
        n = flow_compute(prev.buf, curr.buf, h, w, &p, have_pts ? bp.buf : NULL, npts, cap, &o);
        Py_END_ALLOW_THREADS
        if (n < 0) { PyErr_NoMemory(); goto done; }
        /* the sums of candidates and evaluations too: FlowResult's means, which would cost
           two NumPy reductions per frame, more than this loop */
        long long sum_cand = 0, sum_eval = 0;
        for (int i = 0; i < n; ++i) { sum_cand += o.cand[i]; sum_eval += o.eval[i]; }
        res = Py_BuildValue("(iLL)", n, sum_cand, sum_eval);
    }
done:
    for (size_t i = 0; i < sizeof all / sizeof all[0]; ++i) PyBuffer_Release(all[i]);
    if (have_pts && bp.obj) PyBuffer_Release(&bp);
    return res;
}

static PyObject *py_fullsearch(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer prev, curr, bp, bu, bv;
    int h, w, R, pr;
    if (!PyArg_ParseTuple(args, "y*y*iiiiy*w*w*", &prev, &curr, &h, &w, &R, &pr, &bp, &bu, &bv))
        return NULL;
    PyObject *res = NULL;
    int np = (int)(bp.len / 8);
    const int32_t *q = bp.buf;
    for (int i = 0; i < np; ++i)
        if (q[2 * i] < 0 || q[2 * i] >= w || q[2 * i + 1] < 0 || q[2 * i + 1] >= h) {
            PyErr_SetString(PyExc_ValueError, "a point lies outside the frame");
            np = -1;
            break;
        }
    if (np < 0) {
        /* error set above */
    } else if (R < 0 || R > 64 || pr < 0 || pr > MAX_PATCH_RADIUS || h < 1 || w < 1) {
        PyErr_SetString(PyExc_ValueError, "parameters out of range");
    } else if (check_len(&prev, (Py_ssize_t)h * w, "prev") && check_len(&curr, (Py_ssize_t)h * w, "curr") &&
               check_len(&bu, (Py_ssize_t)np * 4, "u") && check_len(&bv, (Py_ssize_t)np * 4, "v")) {
        int n;
        Py_BEGIN_ALLOW_THREADS
        n = fullsearch(prev.buf, curr.buf, h, w, R, pr, bp.buf, np, bu.buf, bv.buf);
        Py_END_ALLOW_THREADS
        if (n < 0) PyErr_NoMemory(); else res = PyLong_FromLong(n);
    }
    PyBuffer_Release(&prev); PyBuffer_Release(&curr); PyBuffer_Release(&bp);
    PyBuffer_Release(&bu); PyBuffer_Release(&bv);
    return res;
}

static PyMethodDef methods[] = {
    {"compute", py_compute, METH_VARARGS,
     "compute(prev, curr, h, w, params, points|None, x, y, u, v, q, cand, eval)\n"
     "-> (n, sum of cand, sum of eval)"},
    {"fullsearch", py_fullsearch, METH_VARARGS,
     "fullsearch(prev, curr, h, w, radius, patch_radius, points, u, v) -> n"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "_flowcore",
                                    "C kernel of robotapp.flow (bit-identical to reference.py)",
                                    -1, methods, NULL, NULL, NULL, NULL};

/* API_VERSION 2: compute returns (n, sums) instead of n; FlowCore checks it at load time,
   so a kernel built from older source still runs (core.py then takes the old path) */
PyMODINIT_FUNC PyInit__flowcore(void) {
    PyObject *m = PyModule_Create(&moddef);
    if (m && PyModule_AddIntConstant(m, "API_VERSION", 2) < 0) { Py_DECREF(m); return NULL; }
    return m;
}
