/* csglab/kernels/metrics.c: the metrics' kernels: pruned sdf / face triples of a primitive set, the BVH
   and grid over a surface mesh, point-mesh distances and Kluger et al.'s occlusion-aware crossings.
   Python references: csglab.csg.CSGEvaluator and csglab.oa's torch paths; bindings: csglab/_cmetrics.py. */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <omp.h>
#include "build_cpu.h"

#define LANES 8     /* points per block of the batched evaluation (one AVX-512 vector of doubles) */
#define EMPTY 1e150 /* an empty box is (EMPTY, -EMPTY): ~1e300 from any point, still finite */

typedef struct {
    int K, F, kpos;
    const double *w, *b;          /* (3, F*K), (F*K): face-major, column i*K + k */
    const double *delta, *slack;  /* (K,), (K,) */
} Prims;

typedef struct Forest Forest;

/* A box tree: 2^depth leaves of `leaf` items, (2^(depth+1), 6) boxes lo xyz, hi xyz (node 1 the root);
   its items are the triangles tri (n, 9) in leaf order or, where sub is not NULL, the trees order[i] of
   the forest sub. */
typedef struct {
    const double *tri, *box;
    int64_t n;
    int leaf, depth;
    const Forest *sub;
    const int64_t *order;
} Tree;

/* Segment s's tree holds triangles [seg[s], seg[s+1]) of tri and the boxes from row off[s]; `top` is a
   tree of the S trees, one a leaf. */
struct Forest {
    const double *tri, *box;
    int64_t S;
    const int64_t *seg, *off;
    const int32_t *depth;
    int leaf;
    Tree top;
};

static double clamp80(double u) { return u > -80.0 ? u : -80.0; }

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* h (F*K) = the halfspaces at x, hmax (K) their max over each primitive's faces */
static void halfspaces(const Prims *P, const double *x, double *h, double *hmax) {
    int K = P->K, n = P->F * K;
    const double *wx = P->w, *wy = P->w + n, *wz = P->w + 2 * n;
    #pragma omp simd
    for (int j = 0; j < n; j++) h[j] = wx[j] * x[0] + wy[j] * x[1] + wz[j] * x[2] + P->b[j];
    for (int k = 0; k < K; k++) hmax[k] = h[k];
    for (int i = 1; i < P->F; i++) {
        #pragma omp simd
        for (int k = 0; k < K; k++) hmax[k] = h[i * K + k] > hmax[k] ? h[i * K + k] : hmax[k];
    }
}

/* e^x for -80 <= x <= 0 to 2e-14 relative, branch-free so that it inlines and vectorises: x = n ln2 + r
   (Cody-Waite split of ln2, |r| <= ln2/2), e^r by its degree-12 Taylor polynomial, 2^n by its bits. */
static inline double exp_neg(double x) {
    double n = __builtin_floor(x * 1.4426950408889634 + 0.5);
    double r = x - n * 0.6931471803691238 - n * 1.9082149292705877e-10;
    double p = 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0; p = p * r + 1.0 / 3628800.0; p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0; p = p * r + 1.0 / 5040.0; p = p * r + 1.0 / 720.0; p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0; p = p * r + 1.0 / 6.0; p = p * r + 0.5; p = p * r + 1.0; p = p * r + 1.0;
    int64_t bits = ((int64_t)n + 1023) << 52;
    double scale;
    __builtin_memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

/* Phi = m + log sum_i exp(max(delta (h_i - m), -80)) / delta (m = max_i h_i) of the h_i = hy[i s] +
   lam hv[i s] (i < F; hv NULL: 0) and, where dg is not NULL, its derivative sum_i softmax_i hv[i s] */
static double lse_line(const double *hy, const double *hv, int s, int F, double d, double lam, double *dg) {
    double m = -DBL_MAX, sum = 0.0, sd = 0.0;
    for (int i = 0; i < F; i++) {
        double h = hy[i * s] + (hv ? lam * hv[i * s] : 0.0);
        m = h > m ? h : m;
    }
    for (int i = 0; i < F; i++) {
        double g = hv ? hv[i * s] : 0.0, e = exp_neg(clamp80(d * (hy[i * s] + lam * g - m)));
        sum += e; sd += e * g;
    }
    if (dg) *dg = sd / sum;
    return m + log(sum) / d;
}

/* The pruned minima of Phi over the positives (value, arg) and the negatives (DBL_MAX without any) */
static void phi_min(const Prims *P, const double *h, const double *hmax, double *dpos, int *jpos,
                    double *dneg, int *kneg) {
    int K = P->K;
    double upos = DBL_MAX, uneg = DBL_MAX;
    for (int k = 0; k < K; k++) {
        double u = hmax[k] + P->slack[k];
        if (k < P->kpos) upos = u < upos ? u : upos;
        else uneg = u < uneg ? u : uneg;
    }
    *dpos = DBL_MAX; *dneg = DBL_MAX; *jpos = 0; *kneg = 0;
    for (int k = 0; k < K; k++) {
        int neg = k >= P->kpos;
        if (hmax[k] > (neg ? uneg : upos)) continue;
        double phi = lse_line(h + k, NULL, K, P->F, P->delta[k], 0.0, NULL);
        if (!neg && phi < *dpos) { *dpos = phi; *jpos = k; }
        if (neg && phi < *dneg) { *dneg = phi; *kneg = k - P->kpos; }
    }
}

static int argmax_face(const double *h, int F, int K, int k) {
    int a = 0;
    for (int i = 1; i < F; i++) if (h[i * K + k] > h[a * K + k]) a = i;
    return a;
}

/* sdf and the face-label triple (i, j, k) at one point, as csglab.csg.face_triples */
static double triple_at(const Prims *P, const double *h, const double *hmax, int64_t *out) {
    double dpos, dneg;
    int j, kn;
    phi_min(P, h, hmax, &dpos, &j, &dneg, &kn);
    int carved = -dneg > dpos;
    out[0] = argmax_face(h, P->F, P->K, carved ? kn + P->kpos : j);
    out[1] = j;
    out[2] = carved ? kn : -1;
    return carved ? -dneg : dpos;
}

/* sdf (and, where triples is not NULL, the face-label triples) at n points, LANES at a time. Per block of
   lanes, a primitive whose max_i h_i over the lanes' box (h_i at the box centre +- |n_i|.half-size) is
   above every bound max_i h_i + slack of its sign cannot attain the min anywhere in the box: only the
   others (cand) are evaluated, and among them, per lane, those the pruned min of phi_min keeps. */
int csg_sdf(int64_t n, const double *pts, int K, int F, int kpos, const double *w, const double *bias,
            const double *delta, const double *slack, int nthreads, double *sdf, int64_t *triples) {
    int64_t nb = (n + LANES - 1) / LANES, m = (int64_t)F * K;
    int failed = 0;
    #pragma omp parallel num_threads(nthreads)
    {
        double *H = malloc(sizeof(double) * m * LANES), *M = malloc(sizeof(double) * K * LANES);
        double *blo = malloc(sizeof(double) * K), *bhi = malloc(sizeof(double) * K);
        int *cand = malloc(sizeof(int) * K);
        if (!H || !M || !blo || !bhi || !cand) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(static)
        for (int64_t blk = 0; blk < nb; blk++) {
            if (failed) continue;
            int64_t base = blk * LANES;
            int nl = n - base < LANES ? (int)(n - base) : LANES;
            double x[LANES], y[LANES], z[LANES], up[LANES], un[LANES], dp[LANES], dn[LANES], s[LANES];
            double lo[3] = {DBL_MAX, DBL_MAX, DBL_MAX}, hi[3] = {-DBL_MAX, -DBL_MAX, -DBL_MAX};
            int jp[LANES], kn[LANES], act[LANES];
            for (int l = 0; l < LANES; l++) {
                const double *q = pts + 3 * (base + (l < nl ? l : 0));
                x[l] = q[0]; y[l] = q[1]; z[l] = q[2];
                up[l] = un[l] = dp[l] = dn[l] = DBL_MAX; jp[l] = kn[l] = 0;
                for (int c = 0; c < 3; c++) {
                    lo[c] = q[c] < lo[c] ? q[c] : lo[c];
                    hi[c] = q[c] > hi[c] ? q[c] : hi[c];
                }
            }
            double cx = (lo[0] + hi[0]) / 2, cy = (lo[1] + hi[1]) / 2, cz = (lo[2] + hi[2]) / 2;
            double ex = (hi[0] - lo[0]) / 2, ey = (hi[1] - lo[1]) / 2, ez = (hi[2] - lo[2]) / 2;
            for (int k = 0; k < K; k++) blo[k] = bhi[k] = -DBL_MAX;
            for (int i = 0; i < F; i++) {
                #pragma omp simd
                for (int k = 0; k < K; k++) {
                    int64_t j = (int64_t)i * K + k;
                    double hc = w[j] * cx + w[m + j] * cy + w[2 * m + j] * cz + bias[j];
                    double r = fabs(w[j]) * ex + fabs(w[m + j]) * ey + fabs(w[2 * m + j]) * ez;
                    blo[k] = hc - r > blo[k] ? hc - r : blo[k];
                    bhi[k] = hc + r > bhi[k] ? hc + r : bhi[k];
                }
            }
            double bp = DBL_MAX, bn = DBL_MAX;
            for (int k = 0; k < K; k++) {
                double u = bhi[k] + slack[k];
                if (k < kpos) bp = u < bp ? u : bp;
                else bn = u < bn ? u : bn;
            }
            int nc = 0;
            for (int k = 0; k < K; k++) if (blo[k] <= (k < kpos ? bp : bn)) cand[nc++] = k;
            for (int c = 0; c < nc; c++) {
                int k = cand[c];
                double *mk = M + c * LANES;
                for (int i = 0; i < F; i++) {
                    int64_t j = (int64_t)i * K + k;
                    double a = w[j], b = w[m + j], e = w[2 * m + j], f = bias[j];
                    double *hk = H + ((int64_t)c * F + i) * LANES;
                    #pragma omp simd
                    for (int l = 0; l < LANES; l++) {
                        hk[l] = a * x[l] + b * y[l] + e * z[l] + f;
                        mk[l] = i == 0 || hk[l] > mk[l] ? hk[l] : mk[l];
                    }
                }
                double sl = slack[k], *u = k < kpos ? up : un;
                #pragma omp simd
                for (int l = 0; l < LANES; l++) u[l] = mk[l] + sl < u[l] ? mk[l] + sl : u[l];
            }
            for (int c = 0; c < nc; c++) {
                int k = cand[c], neg = k >= kpos, any = 0;
                const double *mk = M + c * LANES, *u = neg ? un : up;
                for (int l = 0; l < LANES; l++) { act[l] = mk[l] <= u[l]; any |= act[l]; }
                if (!any) continue;
                double d = delta[k];
                for (int l = 0; l < LANES; l++) s[l] = 0.0;
                for (int i = 0; i < F; i++) {
                    const double *hk = H + ((int64_t)c * F + i) * LANES;
                    #pragma omp simd
                    for (int l = 0; l < LANES; l++) s[l] += exp_neg(clamp80(d * (hk[l] - mk[l])));
                }
                #pragma omp simd
                for (int l = 0; l < LANES; l++) s[l] = mk[l] + log(s[l]) / d;
                for (int l = 0; l < LANES; l++) {
                    if (!act[l]) continue;
                    if (!neg && s[l] < dp[l]) { dp[l] = s[l]; jp[l] = c; }
                    if (neg && s[l] < dn[l]) { dn[l] = s[l]; kn[l] = c; }
                }
            }
            for (int l = 0; l < nl; l++) {
                int carved = -dn[l] > dp[l];
                sdf[base + l] = carved ? -dn[l] : dp[l];
                if (!triples) continue;
                int o = carved ? kn[l] : jp[l], a = 0;  /* candidate slots */
                for (int i = 1; i < F; i++)
                    if (H[((int64_t)o * F + i) * LANES + l] > H[((int64_t)o * F + a) * LANES + l]) a = i;
                int64_t *t = triples + 3 * (base + l);
                t[0] = a; t[1] = cand[jp[l]]; t[2] = carved ? cand[kn[l]] - kpos : -1;
            }
        }
        free(H); free(M); free(blo); free(bhi); free(cand);
    }
    return failed ? -2 : 0;
}

/* squared distance from p to a + s u */
static double seg_d2(const double *p, const double *a, const double *u, double s) {
    double d[3] = {a[0] + s * u[0] - p[0], a[1] + s * u[1] - p[1], a[2] + s * u[2] - p[2]};
    return dot3(d, d);
}

static double ratio(double num, double den) { return num / (den > 1e-30 ? den : 1e-30); }

/* squared distance from p to triangle t (a, b, c): Ericson, Real-Time Collision Detection 5.1.5, the
   regions in the order of csglab.metrics' numpy version */
static double tri_d2(const double *p, const double *t) {
    const double *a = t, *b = t + 3, *c = t + 6;
    double ab[3], ac[3], ap[3], bp[3], cp[3], bc[3];
    for (int i = 0; i < 3; i++) {
        ab[i] = b[i] - a[i]; ac[i] = c[i] - a[i]; ap[i] = p[i] - a[i]; bp[i] = p[i] - b[i];
        cp[i] = p[i] - c[i]; bc[i] = c[i] - b[i];
    }
    double d1 = dot3(ab, ap), d2 = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp);
    double d5 = dot3(ab, cp), d6 = dot3(ac, cp);
    double va = d3 * d6 - d5 * d4, vb = d5 * d2 - d1 * d6, vc = d1 * d4 - d3 * d2;
    if (d1 <= 0 && d2 <= 0) return dot3(ap, ap);
    if (d3 >= 0 && d4 <= d3) return dot3(bp, bp);
    if (vc <= 0 && d1 >= 0 && d3 <= 0) return seg_d2(p, a, ab, ratio(d1, d1 - d3));
    if (d6 >= 0 && d5 <= d6) return dot3(cp, cp);
    if (vb <= 0 && d2 >= 0 && d6 <= 0) return seg_d2(p, a, ac, ratio(d2, d2 - d6));
    if (va <= 0 && d4 - d3 >= 0 && d5 - d6 >= 0)
        return seg_d2(p, b, bc, ratio(d4 - d3, (d4 - d3) + (d5 - d6)));
    double s = va + vb + vc;
    double inv = 1.0 / (fabs(s) < 1e-30 ? 1e-30 : s);
    double v = vb * inv, u = vc * inv;
    double q[3] = {a[0] + ab[0] * v + ac[0] * u - p[0], a[1] + ab[1] * v + ac[1] * u - p[1],
                   a[2] + ab[2] * v + ac[2] * u - p[2]};
    return dot3(q, q);
}

static double box_d2(const double *bx, const double *p) {
    double s = 0.0;
    for (int c = 0; c < 3; c++) {
        double lo = bx[c] - p[c], hi = p[c] - bx[3 + c];
        double g = lo > hi ? lo : hi;
        s += g > 0 ? g * g : 0.0;
    }
    return s;
}

static Tree tree_of(const Forest *f, int64_t s) {
    Tree t = {f->tri + 9 * f->seg[s], f->box + 6 * f->off[s], f->seg[s + 1] - f->seg[s], f->leaf,
              f->depth[s], NULL, NULL};
    return t;
}

/* The smallest squared distance from p to the tree's triangles below best2 (best2 itself when none is
   nearer): depth first, nearer child first, skipping boxes no nearer than the best so far; returns as
   soon as one is at most stop2. */
static double tree_d2(const Tree *t, const double *p, double best2, double stop2) {
    int64_t node[130];
    double dist[130];
    int sp = 1;
    node[0] = 1; dist[0] = box_d2(t->box + 6, p);
    while (sp) {
        sp--;
        int64_t nd = node[sp];
        if (dist[sp] >= best2) continue;
        int d = 63 - __builtin_clzll((unsigned long long)nd);
        if (d == t->depth) {
            int64_t a = (nd - ((int64_t)1 << d)) * t->leaf, b = a + t->leaf < t->n ? a + t->leaf : t->n;
            for (int64_t i = a; i < b; i++) {
                double e;
                if (t->sub) {
                    Tree u = tree_of(t->sub, t->order[i]);
                    e = tree_d2(&u, p, best2, stop2);
                } else {
                    e = tri_d2(p, t->tri + 9 * i);
                }
                best2 = e < best2 ? e : best2;
                if (best2 <= stop2) return best2;
            }
            continue;
        }
        int64_t l = 2 * nd;
        double dl = box_d2(t->box + 6 * l, p), dr = box_d2(t->box + 6 * (l + 1), p);
        int left = dl <= dr;
        node[sp] = left ? l + 1 : l; dist[sp] = left ? dr : dl; sp++;
        node[sp] = left ? l : l + 1; dist[sp] = left ? dl : dr; sp++;
    }
    return best2;
}

typedef struct { double c[3]; int64_t id; } Item;  /* an item's centre and index */

/* Reorder it[lo, hi) so that position k holds the k-th smallest centre coordinate c, the smaller before
   it and the larger after (quickselect, random pivots, three-way partition: centres tie on a grid). */
static void select_nth(Item *it, int64_t lo, int64_t hi, int64_t k, int c) {
    uint64_t r = 0x9E3779B97F4A7C15ull;
    while (hi - lo > 1) {
        r ^= r << 13; r ^= r >> 7; r ^= r << 17;
        int64_t n = hi - lo;
        double a = it[lo + (int64_t)(r % n)].c[c], b = it[lo + (int64_t)((r >> 21) % n)].c[c];
        double e = it[lo + (int64_t)((r >> 42) % n)].c[c];
        double pivot = a < b ? (b < e ? b : (a < e ? e : a)) : (a < e ? a : (b < e ? e : b));
        int64_t lt = lo, i = lo, gt = hi;
        while (i < gt) {
            Item tmp = it[i];
            if (tmp.c[c] < pivot) { it[i++] = it[lt]; it[lt++] = tmp; }
            else if (tmp.c[c] > pivot) { it[i] = it[--gt]; it[gt] = tmp; }
            else i++;
        }
        if (k < lt) hi = lt;
        else if (k >= gt) lo = gt;
        else return;
    }
}

/* Order the items of one node, positions [first, first + span) of which [first, n) are filled: split at
   the middle position along the longest axis of their centres' box, then each half. */
static void split(Item *it, int64_t first, int64_t n, int64_t span, int leaf) {
    int64_t last = first + span < n ? first + span : n, mid = first + span / 2;
    if (span <= leaf || last - first <= 1) return;
    if (mid < last) {
        double lo[3] = {DBL_MAX, DBL_MAX, DBL_MAX}, hi[3] = {-DBL_MAX, -DBL_MAX, -DBL_MAX};
        for (int64_t i = first; i < last; i++)
            for (int c = 0; c < 3; c++) {
                lo[c] = it[i].c[c] < lo[c] ? it[i].c[c] : lo[c];
                hi[c] = it[i].c[c] > hi[c] ? it[i].c[c] : hi[c];
            }
        int ax = hi[1] - lo[1] > hi[0] - lo[0] ? 1 : 0;
        ax = hi[2] - lo[2] > hi[ax] - lo[ax] ? 2 : ax;
        select_nth(it, first, last, mid, ax);
        split(it, mid, n, span / 2, leaf);
    }
    split(it, first, n, span / 2, leaf);
}

/* A tree over n items with boxes ibox (n, 6, by index): order (n) the items in leaf order, bx its boxes */
static int build(int64_t n, const double *ibox, int leaf, int depth, int64_t *order, double *bx) {
    int64_t leaves = (int64_t)1 << depth;
    Item *it = malloc(sizeof(Item) * (n > 0 ? n : 1));
    if (!it) return -2;
    for (int64_t i = 0; i < n; i++) {
        for (int c = 0; c < 3; c++) it[i].c[c] = (ibox[6 * i + c] + ibox[6 * i + 3 + c]) / 2;
        it[i].id = i;
    }
    split(it, 0, n, leaves * leaf, leaf);
    for (int64_t i = 0; i < n; i++) order[i] = it[i].id;
    free(it);
    for (int64_t j = 0; j < leaves; j++) {
        double *b = bx + 6 * (leaves + j);
        for (int c = 0; c < 3; c++) { b[c] = EMPTY; b[3 + c] = -EMPTY; }
        for (int64_t i = j * leaf; i < (j + 1) * leaf && i < n; i++)
            for (int c = 0; c < 3; c++) {
                const double *e = ibox + 6 * order[i];
                b[c] = e[c] < b[c] ? e[c] : b[c]; b[3 + c] = e[3 + c] > b[3 + c] ? e[3 + c] : b[3 + c];
            }
    }
    for (int64_t j = leaves - 1; j >= 1; j--)
        for (int c = 0; c < 3; c++) {
            const double *l = bx + 12 * j, *r = l + 6;
            bx[6 * j + c] = l[c] < r[c] ? l[c] : r[c];
            bx[6 * j + 3 + c] = l[3 + c] > r[3 + c] ? l[3 + c] : r[3 + c];
        }
    for (int c = 0; c < 6; c++) bx[c] = 0.0;  /* node 0 is unused */
    return 0;
}

/* Build each segment's tree of triangles (order (T): the leaf order, indices into tri; box from row
   off[s]) and the top tree of the segments' root boxes (one a leaf; top_order (S), top_box). */
int tree_build(int64_t S, const int64_t *seg, const int64_t *off, const int32_t *depth, int leaf,
               const double *tri, int top_depth, int nthreads, int64_t *order, double *box,
               int64_t *top_order, double *top_box) {
    int failed = 0;
    #pragma omp parallel for num_threads(nthreads) schedule(dynamic, 1)
    for (int64_t s = 0; s < S; s++) {
        int64_t n = seg[s + 1] - seg[s];
        double *ibox = malloc(sizeof(double) * 6 * (n > 0 ? n : 1));
        if (!ibox) {
            #pragma omp atomic write
            failed = 1;
            continue;
        }
        for (int64_t i = 0; i < n; i++) {
            const double *t = tri + 9 * (seg[s] + i);
            for (int c = 0; c < 3; c++) {
                double lo = t[c] < t[3 + c] ? t[c] : t[3 + c], hi = t[c] > t[3 + c] ? t[c] : t[3 + c];
                ibox[6 * i + c] = lo < t[6 + c] ? lo : t[6 + c];
                ibox[6 * i + 3 + c] = hi > t[6 + c] ? hi : t[6 + c];
            }
        }
        if (build(n, ibox, leaf, depth[s], order + seg[s], box + 6 * off[s])) {
            #pragma omp atomic write
            failed = 1;
        }
        for (int64_t i = 0; i < n; i++) order[seg[s] + i] += seg[s];
        free(ibox);
    }
    double *roots = malloc(sizeof(double) * 6 * (S > 0 ? S : 1));
    if (failed || !roots) { free(roots); return -2; }
    for (int64_t s = 0; s < S; s++)
        for (int c = 0; c < 6; c++) roots[6 * s + c] = box[6 * (off[s] + 1) + c];
    int rc = build(S, roots, 1, top_depth, top_order, top_box);
    free(roots);
    return rc;
}

/* Bin triangles (T, 9) by the grid cell (cube of side h from lo, dims cells an axis) of their centroid:
   start (cells + 1) and item (T) in counting-sort order; *spill the farthest a triangle reaches out of
   its cell. */
int grid_build(int64_t T, const double *tri, const double *lo, double h, const int64_t *dims, int32_t *start,
               int32_t *item, double *spill) {
    int64_t cells = dims[0] * dims[1] * dims[2];
    int64_t *cell = malloc(sizeof(int64_t) * (T > 0 ? T : 1));
    if (!cell) return -2;
    for (int64_t c = 0; c <= cells; c++) start[c] = 0;
    double out = 0.0;
    for (int64_t i = 0; i < T; i++) {
        const double *t = tri + 9 * i;
        int64_t q[3];
        for (int c = 0; c < 3; c++) {
            double f = ((t[c] + t[3 + c] + t[6 + c]) / 3.0 - lo[c]) / h;
            q[c] = (int64_t)f;
            q[c] = q[c] < 0 ? 0 : (q[c] >= dims[c] ? dims[c] - 1 : q[c]);
            for (int v = 0; v < 3; v++) {
                double x = t[3 * v + c], below = lo[c] + q[c] * h - x, above = x - (lo[c] + (q[c] + 1) * h);
                out = below > out ? below : out;
                out = above > out ? above : out;
            }
        }
        cell[i] = (q[0] * dims[1] + q[1]) * dims[2] + q[2];
        start[cell[i] + 1]++;
    }
    for (int64_t c = 0; c < cells; c++) start[c + 1] += start[c];
    for (int64_t i = 0; i < T; i++) item[start[cell[i]]++] = (int32_t)i;
    for (int64_t c = cells; c > 0; c--) start[c] = start[c - 1];
    start[0] = 0;
    free(cell);
    *spill = out;
    return 0;
}

/* The squared gap along one axis between a point (fraction fr of its cell) and the cell d cells away,
   less the spill */
static double gap(int64_t d, double fr, double h, double spill) {
    double g = (d > 0 ? d - fr : (d < 0 ? -d - 1 + fr : 0.0)) * h - spill;
    return g > 0 ? g * g : 0.0;
}

static Forest forest_of(const double *tri, const double *box, int64_t S, const int64_t *seg,
                        const int64_t *off, const int32_t *depth, int leaf, const double *top_box,
                        const int64_t *top_order, int top_depth) {
    Forest f = {tri, box, S, seg, off, depth, leaf, {NULL, top_box, S, 1, top_depth, NULL, top_order}};
    return f;
}

/* The distance from each point to the forest's triangles: first the grid cells within `rings` of the
   point's (exact once the best is within the rings: an unvisited triangle is at least
   (rings + the point's distance to its cell's nearest face) h - spill away), else the forest from the
   best of those. */
int mesh_distance(int64_t n, const double *pts, const double *tri, const double *box, int64_t S,
                  const int64_t *seg, const int64_t *off, const int32_t *depth, int leaf,
                  const double *top_box, const int64_t *top_order, int top_depth, const double *lo, double h,
                  const int64_t *dims, const int32_t *start, const int32_t *item, double spill, int rings,
                  int nthreads, double *out) {
    if (S == 0) return -1;
    Forest f = forest_of(tri, box, S, seg, off, depth, leaf, top_box, top_order, top_depth);
    f.top.sub = &f;
    #pragma omp parallel num_threads(nthreads)
    {
    int64_t prev = -1;  /* this thread's previous point */
    #pragma omp for schedule(dynamic, 256)
    for (int64_t p = 0; p < n; p++) {
        const double *y = pts + 3 * p;
        int64_t q[3];
        double m = 0.5, best = DBL_MAX, fr[3];
        int inside = 1;
        for (int c = 0; c < 3; c++) {
            double f = (y[c] - lo[c]) / h;
            inside &= f >= 0 && f < dims[c];
            q[c] = inside ? (int64_t)f : 0;
            fr[c] = f - q[c];
            double e = fr[c] < 1 - fr[c] ? fr[c] : 1 - fr[c];
            m = e < m ? e : m;
        }
        int done = 0;
        for (int r = 0; r <= rings && inside && !done; r++) {
            for (int64_t a = q[0] - r; a <= q[0] + r; a++) {
                if (a < 0 || a >= dims[0]) continue;
                double ga = gap(a - q[0], fr[0], h, spill);
                for (int64_t b = q[1] - r; b <= q[1] + r; b++) {
                    if (b < 0 || b >= dims[1]) continue;
                    double gb = ga + gap(b - q[1], fr[1], h, spill);
                    int64_t shell = llabs(a - q[0]) == r || llabs(b - q[1]) == r;
                    for (int64_t c = q[2] - r; c <= q[2] + r; c += shell ? 1 : 2 * r) {
                        if (c < 0 || c >= dims[2] || gb + gap(c - q[2], fr[2], h, spill) >= best) continue;
                        int64_t k = (a * dims[1] + b) * dims[2] + c;
                        for (int32_t i = start[k]; i < start[k + 1]; i++) {
                            double e = tri_d2(y, tri + 9 * (int64_t)item[i]);
                            best = e < best ? e : best;
                        }
                    }
                }
            }
            double bound = (r + m) * h - spill;
            done = bound > 0 && best <= bound * bound;
        }
        if (!done && prev >= 0) {  /* d(y) <= d(y') + |y - y'|, y' the previous point (a neighbour, mostly) */
            const double *z = pts + 3 * prev;
            double e[3] = {y[0] - z[0], y[1] - z[1], y[2] - z[2]}, u = out[prev] + sqrt(dot3(e, e));
            best = u * u < best ? u * u : best;
        }
        out[p] = sqrt(done ? best : tree_d2(&f.top, y, best, -1.0));
        prev = p;
    }
    }
    return 0;
}

/* Newton's method on the convex g from `start` (g > 0 there) towards `stop`: the root nearest start
   (1, *root) or none in between (0). Tangents under-estimate a convex g, so the iterates never pass
   a root; there is none where g stops decreasing towards stop or a step passes it. */
static int newton(const double *hy, const double *hv, int K, int F, double d, double start, double stop,
                  int iters, double tol, double *root) {
    double dir = stop > start ? 1.0 : -1.0, dg, lam = start;
    double g = lse_line(hy, hv, K, F, d, lam, &dg);
    for (int it = 0; it < iters; it++) {
        double slope = dir * dg;
        if (slope >= 0) return 0;
        double step = g / -slope;
        lam += dir * step;
        if ((lam - stop) * dir > 0) return 0;
        g = lse_line(hy, hv, K, F, d, lam, &dg);
        if (g <= 0 || step <= tol) { *root = lam; return 1; }
    }
    return 0;
}

/* 1 where every point of the segment piece lam in [a, b] is off the CSG surface by more than tol, by the
   bounds max_i h_i <= Phi_j <= max_i h_i + slack_j at both ends (h is affine along the segment, from
   hy = h(y), hv = n.v): primitive k's crossings there need no search. Off where a negative holds the
   piece deep inside (carved); for positive k, where another positive holds it deep inside and every
   negative has a face beyond tol (buried); for negative k, where every positive has one (empty space). */
static int off_surface(const Prims *P, const double *hy, const double *hv, int k, double a, double b,
                       double tol, int *in, int *out) {
    int K = P->K, kp = P->kpos;
    for (int j = 0; j < K; j++) { in[j] = 1; out[j] = 0; }
    for (int i = 0; i < P->F; i++) {
        #pragma omp simd
        for (int j = 0; j < K; j++) {
            double ha = hy[i * K + j] + a * hv[i * K + j], hb = hy[i * K + j] + b * hv[i * K + j];
            double deep = -tol - P->slack[j];
            in[j] &= ha < deep && hb < deep;
            out[j] |= ha > tol && hb > tol;
        }
    }
    int deep_pos = 0, deep_neg = 0, pos_out = 1, neg_out = 1;
    for (int j = 0; j < K; j++) {
        if (j == k) continue;
        if (j < kp) { deep_pos |= in[j]; pos_out &= out[j]; }
        else { deep_neg |= in[j]; neg_out &= out[j]; }
    }
    return deep_neg || (k < kp ? deep_pos && neg_out : pos_out);
}

static int64_t find(const int64_t *a, int64_t n, int64_t key) {
    int64_t lo = 0, hi = n;
    while (lo < hi) { int64_t md = (lo + hi) / 2; if (a[md] < key) lo = md + 1; else hi = md; }
    return lo < n && a[lo] == key ? lo : -1;
}

int kluger(int64_t n, const double *pts, const double *origin, const double *dnear, int K, int F, int kpos,
           const double *w, const double *bias, const double *delta, const double *slack,
           const double *tri, const double *box, int64_t S, const int64_t *seg, const int64_t *off,
           const int32_t *depth, int leaf, const double *top_box, const int64_t *top_order, int top_depth,
           const int64_t *labels, double on_tol, double widen, int iters, double tol, int nthreads,
           double *out) {
    Prims P = {K, F, kpos, w, bias, delta, slack};
    Forest f = forest_of(tri, box, S, seg, off, depth, leaf, top_box, top_order, top_depth);
    int failed = 0, m = F * K;
    #pragma omp parallel num_threads(nthreads)
    {
        double *h = malloc(sizeof(double) * m), *hmax = malloc(sizeof(double) * K);
        double *hy = malloc(sizeof(double) * m), *hv = malloc(sizeof(double) * m);
        double *lo = malloc(sizeof(double) * K), *hi = malloc(sizeof(double) * K);
        int *bad = malloc(sizeof(int) * K), *ord = malloc(sizeof(int) * K);
        int *in = malloc(sizeof(int) * K), *outside = malloc(sizeof(int) * K);
        if (!h || !hmax || !hy || !hv || !lo || !hi || !bad || !ord || !in || !outside) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(dynamic, 64)
        for (int64_t p = 0; p < n; p++) {
            if (failed) continue;
            const double *y = pts + 3 * p;
            double v[3] = {origin[0] - y[0], origin[1] - y[1], origin[2] - y[2]};
            double vn = sqrt(dot3(v, v)), best = dnear[p];
            out[p] = best;
            if (vn <= 0) continue;
            /* the segment y + lam v, lam in [0, 1], clipped to every sharp polytope (Cyrus-Beck) */
            #pragma omp simd
            for (int j = 0; j < m; j++) {
                hy[j] = w[j] * y[0] + w[m + j] * y[1] + w[2 * m + j] * y[2] + bias[j];
                hv[j] = w[j] * v[0] + w[m + j] * v[1] + w[2 * m + j] * v[2];
            }
            for (int k = 0; k < K; k++) { lo[k] = 0.0; hi[k] = 1.0; bad[k] = 0; }
            for (int i = 0; i < F; i++) {
                #pragma omp simd
                for (int k = 0; k < K; k++) {
                    double e = hy[i * K + k], f = hv[i * K + k], r = -e / (f != 0 ? f : 1.0);
                    lo[k] = f < 0 && r > lo[k] ? r : lo[k];
                    hi[k] = f > 0 && r < hi[k] ? r : hi[k];
                    bad[k] |= f == 0 && e > 0;
                }
            }
            int nc = 0;
            for (int k = 0; k < K; k++) {  /* insertion by exit, farthest first */
                if (bad[k] || lo[k] >= hi[k]) continue;
                int s = nc++;
                while (s > 0 && hi[ord[s - 1]] < hi[k]) { ord[s] = ord[s - 1]; s--; }
                ord[s] = k;
            }
            for (int c = 0; c < nc; c++) {
                int k = ord[c];
                /* a crossing counts only farther than best from y (its face is at most that far) */
                double a = best / vn > lo[k] ? best / vn : lo[k];
                double b = hi[k] + widen < 1.0 ? hi[k] + widen : 1.0;
                if (b * vn <= best) break;  /* sorted by exit: no later primitive can do better */
                if (a >= hi[k]) continue;
                a = a - widen > 0.0 ? a - widen : 0.0;
                if (off_surface(&P, hy, hv, k, a, b, on_tol, in, outside)) continue;
                const double *ey = hy + k, *ev = hv + k;
                double dk = delta[k], roots[2];
                int nr = 0;
                /* the root nearest each end where g > 0; when g(b) > 0 and there is none from b, g > 0
                   on [a, b] (convexity) */
                if (lse_line(ey, ev, K, F, dk, b, NULL) > 0) {
                    if (!newton(ey, ev, K, F, dk, b, a, iters, tol, roots)) continue;
                    nr = 1;
                }
                if (lse_line(ey, ev, K, F, dk, a, NULL) > 0
                    && newton(ey, ev, K, F, dk, a, b, iters, tol, roots + nr))
                    nr++;
                for (int r = 0; r < nr; r++) {
                    double x[3] = {y[0] + roots[r] * v[0], y[1] + roots[r] * v[1], y[2] + roots[r] * v[2]};
                    double dx[3] = {x[0] - y[0], x[1] - y[1], x[2] - y[2]};
                    double reach = sqrt(dot3(dx, dx));
                    if (reach <= best) continue;
                    int64_t lab[3];
                    halfspaces(&P, x, h, hmax);
                    if (fabs(triple_at(&P, h, hmax, lab)) > on_tol) continue;  /* buried or carved away */
                    /* the face crossed: (i, k, none) on positive k, (i, the positive at x, k) on negative k,
                       as the code i + F (j + K+ (k + 1)) */
                    int neg = k >= kpos;
                    int64_t j = neg ? lab[1] : k, kk = neg ? k - kpos + 1 : 0;
                    int64_t code = argmax_face(h, F, K, k) + (int64_t)F * (j + (int64_t)kpos * kk);
                    int64_t s = find(labels, S, code);
                    double d2 = reach * reach;
                    if (s >= 0) {
                        Tree t = tree_of(&f, s);
                        d2 = tree_d2(&t, y, d2, best * best);
                    }
                    best = sqrt(d2) > best ? sqrt(d2) : best;
                }
            }
            out[p] = best;
        }
        free(h); free(hmax); free(hy); free(hv); free(lo); free(hi); free(bad); free(ord);
        free(in); free(outside);
    }
    return failed ? -2 : 0;
}
