/* csglab/kernels/trace.c: sphere tracing of the CSG's approximate SDF with interval halving at the hit,
   normals and face triples per ray. Python reference: csglab.render's torch tracer; bindings:
   csglab/_ctrace.py. */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <omp.h>
#include "build_cpu.h"

/* One primitive set seen from the ray origin o. Along a ray o + t d the halfspace of face i of
   primitive k is h_ik(t) = a[j] + t s[j], j = i Kp + k (face-major, Kp = K rounded up to 16):
   a = n.o + b is the same for every ray, s = n.d is the ray's own (`slopes`). */
typedef struct {
    int K, F, kpos, Kp;
    const float *nx, *ny, *nz, *a, *delta, *slack, *nrm;  /* nrm: the unit normals (K, F, 3) */
} Model;

typedef struct { float dpos, dneg; int jpos, jneg; } Mins;  /* min phi+ and phi- and their argmins */

static inline float hface(const Model *m, const float *s, int i, int k, float t) {
    int j = i * m->Kp + k;
    return m->a[j] + t * s[j];
}

static void slopes(const Model *m, const float *d, float *restrict s) {
    #pragma omp simd aligned(s : 64)
    for (int j = 0; j < m->F * m->Kp; j++) s[j] = m->nx[j] * d[0] + m->ny[j] * d[1] + m->nz[j] * d[2];
}

/* phi_k = mx + log sum_i exp(max(delta (h_i - mx), -80)) / delta, mx = max_i h_i */
static float lse(const Model *m, const float *s, int k, float mx, float t) {
    float d = m->delta[k], sum = 0.f;
    for (int i = 0; i < m->F; i++) {
        float u = d * (hface(m, s, i, k, t) - mx);
        sum += expf(u < -80.f ? -80.f : u);
    }
    return mx + logf(sum) / d;
}

/* min and first argmin of phi_k over k in [lo, hi), evaluated only where hmax_k <= thr
   (thr = min (hmax + slack) over the range: phi_k >= hmax_k > thr >= the min elsewhere) and
   hmax_k < the least phi so far (phi_k >= hmax_k, a later k wins only by being smaller) */
static float phi_min(const Model *m, const float *s, int lo, int hi, const float *hmax, float thr,
                     float t, int *arg) {
    float best = FLT_MAX;
    int a = lo;
    for (int k = lo; k < hi; k++) {
        if (hmax[k] > thr || hmax[k] >= best) continue;
        float phi = lse(m, s, k, hmax[k], t);
        if (phi < best) { best = phi; a = k; }
    }
    *arg = a;
    return best;
}

/* sdf = max(min phi+, -min phi-) at o + t d, its mins in *o; with near > 0, where the lower bound
   max(min hmax+, -min (hmax- + slack)) exceeds near, the bound (and *o is left unset). Since
   hmax <= phi <= hmax + slack: where -min hmax- <= min hmax+ the negatives cannot win (o->dneg is
   then FLT_MAX); without need_pos, where min (hmax+ + slack) < -min phi- the positives cannot. */
static float csg_sdf(const Model *m, const float *s, float *hmax, float t, float near, int need_pos,
                     Mins *o) {
    /* hmax_k = max_i h_ik(t), then the mins of hmax and hmax + slack over positives and negatives */
    for (int kb = 0; kb < m->Kp; kb += 16) {  /* 16 primitives at a time, kept in registers */
        float mx[16];
        #pragma omp simd
        for (int l = 0; l < 16; l++) mx[l] = hface(m, s, 0, kb + l, t);
        for (int i = 1; i < m->F; i++) {
            #pragma omp simd
            for (int l = 0; l < 16; l++) {
                float h = hface(m, s, i, kb + l, t);
                mx[l] = h > mx[l] ? h : mx[l];
            }
        }
        #pragma omp simd
        for (int l = 0; l < 16; l++) hmax[kb + l] = mx[l];
    }
    float mp = FLT_MAX, up = FLT_MAX, mn = FLT_MAX, un = FLT_MAX;
    for (int k = 0; k < m->kpos; k++) {
        float u = hmax[k] + m->slack[k];
        mp = hmax[k] < mp ? hmax[k] : mp;
        up = u < up ? u : up;
    }
    for (int k = m->kpos; k < m->K; k++) {
        float u = hmax[k] + m->slack[k];
        mn = hmax[k] < mn ? hmax[k] : mn;
        un = u < un ? u : un;
    }
    int neg = m->kpos < m->K;
    float lb = neg && -un > mp ? -un : mp;
    if (near > 0.f && lb > near) return lb;
    o->dneg = FLT_MAX; o->jneg = m->kpos;
    if (!neg || -mn <= mp) return o->dpos = phi_min(m, s, 0, m->kpos, hmax, up, t, &o->jpos);
    o->dneg = phi_min(m, s, m->kpos, m->K, hmax, un, t, &o->jneg);
    if (!need_pos && up < -o->dneg) return -o->dneg;
    o->dpos = phi_min(m, s, 0, m->kpos, hmax, up, t, &o->jpos);
    return o->dpos > -o->dneg ? o->dpos : -o->dneg;
}

/* At a surface point: the unit outward normal sign sum_i softmax(delta h)_i n_i of the answering
   primitive (the nearest negative where it carves, -phi- > phi+, else the nearest positive) and the
   face triple (argmax_i h_i of that primitive, positive j, negative k or -1). */
static void surface(const Model *m, const float *s, float *hmax, float t, float *nout, int64_t *fout) {
    Mins o;
    csg_sdf(m, s, hmax, t, 0.f, 1, &o);
    int owner = o.jpos, kneg = -1;
    float sign = 1.f;
    if (m->kpos < m->K && -o.dneg > o.dpos) { owner = o.jneg; kneg = o.jneg - m->kpos; sign = -1.f; }
    float d = m->delta[owner], hm = -FLT_MAX, sum = 0.f, g[3] = {0.f, 0.f, 0.f};
    int face = 0;
    for (int i = 0; i < m->F; i++) {
        float h = hface(m, s, i, owner, t);
        if (h > hm) { hm = h; face = i; }
    }
    for (int i = 0; i < m->F; i++) {
        float u = d * hface(m, s, i, owner, t) - d * hm;
        sum += expf(u < -80.f ? -80.f : u);
    }
    for (int i = 0; i < m->F; i++) {
        float u = d * hface(m, s, i, owner, t) - d * hm;
        float w = expf(u < -80.f ? -80.f : u) / sum;
        const float *n = m->nrm + ((int64_t)owner * m->F + i) * 3;
        g[0] += w * n[0]; g[1] += w * n[1]; g[2] += w * n[2];
    }
    float norm = sqrtf(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
    norm = norm > 1e-12f ? norm : 1e-12f;
    for (int c = 0; c < 3; c++) nout[c] = sign * g[c] / norm;
    fout[0] = face; fout[1] = o.jpos; fout[2] = kneg;
}

/* One ray o + t d: [t0, t1] spans its entry into and exit from the union of the spheres
   |o + t d - c| = R (sph: c - o and |c - o|^2 - R^2); march t <- t + max(step_scale sdf, min_step)
   from t0 until sdf < 0 (a hit), t > t1 or max_steps; halve [last point outside, first inside]
   bisect_steps times; the normal and face triple at the hit (0 and -1 where it misses).
   s (F Kp) and hmax (Kp) are the thread's scratch. */
static void trace_ray(const Model *m, float *s, float *hmax, const float *d, int ns, const float *sph,
                      float min_step, float step_scale, int max_steps, int bisect_steps, float near,
                      float *t_out, uint8_t *hit_out, int32_t *steps_out, float *nout, int64_t *fout) {
    float t0 = FLT_MAX, t1 = -FLT_MAX;
    for (int c = 0; c < ns; c++) {
        float b = d[0] * sph[4 * c] + d[1] * sph[4 * c + 1] + d[2] * sph[4 * c + 2];
        float disc = b * b - sph[4 * c + 3];
        if (disc < 0.f) continue;
        float root = sqrtf(disc);
        t0 = b - root < t0 ? b - root : t0;
        t1 = b + root > t1 ? b + root : t1;
    }
    t0 = t0 > 0.f ? t0 : 0.f;
    float t = t0, tp = t0;
    int st = 0, hit = 0;
    Mins mins;
    if (t1 >= t0) slopes(m, d, s);
    for (int it = 0; t1 >= t0 && it < max_steps; it++) {
        float sd = csg_sdf(m, s, hmax, t, near, 0, &mins);
        if (sd < 0.f) { hit = 1; break; }
        tp = t;
        float step = step_scale * sd;
        t += step > min_step ? step : min_step;
        st++;
        if (!(t <= t1)) break;
    }
    if (hit) {
        float lo = tp, hi = t;
        for (int i = 0; i < bisect_steps; i++) {
            float mid = 0.5f * (lo + hi);
            int inside = csg_sdf(m, s, hmax, mid, 0.f, 0, &mins) < 0.f;
            hi = inside ? mid : hi;
            lo = inside ? lo : mid;
        }
        t = 0.5f * (lo + hi);
        surface(m, s, hmax, t, nout, fout);
    } else {
        nout[0] = nout[1] = nout[2] = 0.f;
        fout[0] = fout[1] = fout[2] = -1;
    }
    *t_out = t; *hit_out = (uint8_t)hit; *steps_out = st;
}

/* Every ray of dirs (n, 3) from origin; w (3, F K) and bias (F K) in columns i K + k (the
   evaluator's layout), spheres sc (ns, 3), sr (ns). Returns 0, or -2 where a work buffer could not
   be allocated. */
int csg_trace(int n, const float *dirs, const float *origin, int K, int F, int kpos,
              const float *w, const float *bias, const float *delta, const float *slack,
              const float *nrm, int ns, const float *sc, const float *sr,
              float min_step, float step_scale, int max_steps, int bisect_steps, float near,
              int nthreads, float *t_out, uint8_t *hit_out, int32_t *steps_out,
              float *normals, int64_t *faces) {
    int Kp = (K + 15) & ~15;
    int64_t FK = (int64_t)F * Kp;
    float *buf = aligned_alloc(64, sizeof(float) * 4 * FK);
    float *sph = malloc(sizeof(float) * 4 * (ns > 0 ? ns : 1));
    if (!buf || !sph) { free(buf); free(sph); return -2; }
    for (int i = 0; i < F; i++)
        for (int k = 0; k < Kp; k++) {
            int j = i * Kp + k, src = i * K + k;
            float nx = k < K ? w[src] : 0.f, ny = k < K ? w[F * K + src] : 0.f;
            float nz = k < K ? w[2 * F * K + src] : 0.f;
            buf[j] = nx; buf[FK + j] = ny; buf[2 * FK + j] = nz;
            buf[3 * FK + j] = k < K ? nx * origin[0] + ny * origin[1] + nz * origin[2] + bias[src] : 0.f;
        }
    Model m = {K, F, kpos, Kp, buf, buf + FK, buf + 2 * FK, buf + 3 * FK, delta, slack, nrm};
    for (int c = 0; c < ns; c++) {
        float cx = sc[3 * c] - origin[0], cy = sc[3 * c + 1] - origin[1], cz = sc[3 * c + 2] - origin[2];
        sph[4 * c] = cx; sph[4 * c + 1] = cy; sph[4 * c + 2] = cz;
        sph[4 * c + 3] = (cx * cx + cy * cy + cz * cz) - sr[c] * sr[c];
    }
    int failed = 0;
    #pragma omp parallel num_threads(nthreads)
    {
        float *s = aligned_alloc(64, sizeof(float) * FK), *hmax = aligned_alloc(64, sizeof(float) * Kp);
        if (!s || !hmax) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(dynamic, 64)
        for (int r = 0; r < n; r++)
            if (s && hmax)
                trace_ray(&m, s, hmax, dirs + 3 * (int64_t)r, ns, sph, min_step, step_scale, max_steps,
                          bisect_steps, near, t_out + r, hit_out + r, steps_out + r, normals + 3 * (int64_t)r,
                          faces + 3 * (int64_t)r);
        free(s); free(hmax);
    }
    free(buf); free(sph);
    return failed ? -2 : 0;
}
