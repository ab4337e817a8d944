/* render.c — shadow tables, the view ray cast and the shading of one view.
 *
 * Cost model (small: n_pt = 4096 grid points, 1024 pixel rays):
 *   per rotation: n_led x n_pt soft-shadow marches (a few to ~30 steps each)
 *                 plus a box blur, stored as two float tables;
 *   per view:     n_pix ray casts, then n_led x n_pix shading evaluations
 *                 (anisotropic GGX + Oren-Nayar, 8 table gathers; on a
 *                 weave's yarns the fibre lobe of sim-private.h instead of
 *                 GGX, a few flops outside 5 beta of its cone).
 * All in float32 except geometry set-up (double); no reduction crosses
 * threads, so results do not depend on the thread count.
 *
 * Tables are per rotation in slots: a slot is computed by the first thread
 * that needs it (the others wait on the condition variable), counted while
 * in use, and the least recently used idle slot is recycled when the
 * memory cap (512 MiB, at least two slots) is reached.
 */
#include "sim/sim-private.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define SLOT_CAP_BYTES (512.0 * 1024 * 1024)

static int g_threads;

void btf_sim_set_threads(int n) { g_threads = n > 0 ? n : 0; }

int btf_sim__threads(void)
{
  if (g_threads > 0) return g_threads;
  const char *e = getenv("BTF_SIM_THREADS");
  int n = e ? atoi(e) : 0;
  if (n <= 0) n = (int)sysconf(_SC_NPROCESSORS_ONLN);
  return n < 1 ? 1 : n > 64 ? 64 : n;
}

/* ---- material lifetime ---------------------------------------------------- */
int btf_sim_material_new_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                                btf_sim_material_t **out, btf_error_t *err)
{
  *out = NULL;
  if (!rig || !p || rig->width < 1 || rig->height < 1 || rig->n_led < 1)
    return btf_error_set(err, BTF_EINVAL, "sim: bad rig or parameters");
  if (p->relief < 0 || p->relief > BTF_SIM_RELIEF_PIT || !(p->penumbra_deg > 0) ||
      !(p->alpha_u > 0) || !(p->alpha_v > 0))
    return btf_error_set(err, BTF_EINVAL,
                         "sim: relief %d, penumbra %g deg, alpha %g/%g: out of range",
                         p->relief, p->penumbra_deg, p->alpha_u, p->alpha_v);
  btf_sim_material_t *m = calloc(1, sizeof *m);
  if (!m) return btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
  if (btf_rig_copy(&m->rig, rig)) {
    free(m);
    return btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
  }
  m->p = *p;
  /* A finer grid than 4 per texel changes little (the ray count per texel
   * is what antialiases); paper-size rigs use 2 to keep the tables at
   * ~100 MB per rotation. A camera pixel integrates its whole footprint;
   * 2 x 2 rays alias the sub-texel relief into texel-specific jumps over
   * the view direction that no real BTF has. Measured on the 12 `small`
   * leathers (log-space rank-32 residual, RMS): 2 x 2 rays 0.09-0.39,
   * 4 x 4 rays 0.05-0.27, 8 x 8 rays 0.04-0.22 at 4x the cost again, so
   * 4 x 4 it is where the texel count allows. */
  m->ss = (double)rig->width * rig->height <= 64.0 * 64 ? 4 : 2;
  m->ps = (double)rig->width * rig->height <= 64.0 * 64 ? 4 : 2;
  m->hw = rig->width * m->ss;
  m->hh = rig->height * m->ss;
  m->n_pt = m->hw * m->hh;
  m->n_az = 128;
  m->tan_penumbra = (float)tan(p->penumbra_deg * M_PI / 180);
  m->blur_r = (int)ceil(0.75 * m->ss);
  pthread_mutex_init(&m->lock, NULL);
  pthread_cond_init(&m->cond, NULL);
  double slot_bytes = 2.0 * rig->n_led * m->n_pt * sizeof(float);
  int ns = (int)(SLOT_CAP_BYTES / slot_bytes);
  m->n_slots = ns < 2 ? 2 : ns > rig->n_rot ? rig->n_rot : ns;
  if (m->n_slots > 64) m->n_slots = 64;
  m->slots = calloc((size_t)m->n_slots, sizeof *m->slots);
  if (!m->slots) {
    btf_sim_material_free(m);
    return btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
  }
  for (int i = 0; i < m->n_slots; i++) m->slots[i].rot = -1;
  int rc = btf_sim__build_maps(m, err);
  if (rc) {
    btf_sim_material_free(m);
    return rc;
  }
  *out = m;
  return 0;
}

int btf_sim_material_new(const btf_rig_t *rig, const char *cls, uint64_t seed,
                         btf_sim_material_t **out, btf_error_t *err)
{
  btf_sim_params_t p;
  int rc = btf_sim_params_draw(cls, seed, &p, err);
  return rc ? rc : btf_sim_material_new_params(rig, &p, out, err);
}

const btf_sim_params_t *btf_sim_material_params(const btf_sim_material_t *m) { return &m->p; }

void btf_sim_material_free(btf_sim_material_t *m)
{
  if (!m) return;
  for (int i = 0; m->slots && i < m->n_slots; i++) {
    free(m->slots[i].shadow);
    free(m->slots[i].e_nbr);
  }
  free(m->slots);
  free(m->height);
  free(m->nrm);
  free(m->tng);
  free(m->alb);
  free(m->f0);
  free(m->au);
  free(m->av);
  free(m->vis);
  free(m->fib);
  free(m->horizon);
  pthread_mutex_destroy(&m->lock);
  pthread_cond_destroy(&m->cond);
  btf_rig_free(&m->rig);
  free(m);
}

/* ---- per-rotation tables -------------------------------------------------- */
typedef struct table_ctx {
  btf_sim_material_t *m;
  btf_sim__slot_t *s;
} table_ctx_t;

static void table_task(void *arg, int led)
{
  table_ctx_t *c = arg;
  btf_sim_material_t *m = c->m;
  int n = m->n_pt, hw = m->hw, hh = m->hh, r = m->blur_r;
  double d[3];
  btf_rig_light_dir(&m->rig, c->s->rot, led, d);
  float *sh = c->s->shadow + (size_t)led * n, *en = c->s->e_nbr + (size_t)led * n;
  float *tmp = malloc((size_t)n * sizeof(float));
  /* Same formula as btf_sim__vis, with the azimuth bin hoisted. */
  double st = hypot(d[0], d[1]), slope = st > 1e-9 ? d[2] / st : 1e9;
  double a = st > 1e-9 ? atan2(d[1], d[0]) / (2 * M_PI) * m->n_az : 0;
  if (a < 0) a += m->n_az;
  int a0 = (int)a;
  if (a0 >= m->n_az) a0 = 0;
  int a1 = a0 + 1 == m->n_az ? 0 : a0 + 1;
  float f = (float)(a - floor(a)), sl = (float)slope, itp = 0.5f / m->tan_penumbra;
  const float *h0 = m->horizon + (size_t)a0 * n, *h1 = m->horizon + (size_t)a1 * n;
  const float dx = (float)d[0], dy = (float)d[1], dz = (float)d[2];
  for (int pt = 0; pt < n; pt++) {
    const float *nv = m->nrm + 3 * pt;
    float cosl = nv[0] * dx + nv[1] * dy + nv[2] * dz;
    float v = 0.5f + (sl - (h0[pt] + (h1[pt] - h0[pt]) * f)) * itp;
    v = v < 0 ? 0 : v > 1 ? 1 : v;
    /* A grid point turned away from the light is in attached shadow; the
     * interpolation at hit points then darkens toward the terminator. */
    sh[pt] = cosl > 0 ? v * v * (3 - 2 * v) : 0;
    en[pt] = cosl > 0 ? cosl * sh[pt] : 0;
  }
  if (!tmp) return;  /* unblurred E_nbr is still a valid (local) estimate */
  /* Separable wrapping box blur (running sums; deterministic order): the
   * irradiance the neighbourhood receives. tmp holds the row pass. */
  float inv = 1.0f / (2 * r + 1);
  for (int y = 0; y < hh; y++) {
    const float *row = en + (size_t)y * hw;
    float s = 0;
    for (int k = -r; k <= r; k++) s += row[((k % hw) + hw) % hw];
    for (int x = 0; x < hw; x++) {
      tmp[(size_t)y * hw + x] = s * inv;
      int add = x + r + 1, sub = x - r;
      add = add >= hw ? add % hw : add;
      sub = sub < 0 ? ((sub % hw) + hw) % hw : sub;
      s += row[add] - row[sub];
    }
  }
  for (int y = 0; y < hh; y++) {
    float *o = en + (size_t)y * hw;
    for (int x = 0; x < hw; x++) o[x] = 0;
    for (int k = -r; k <= r; k++) {
      const float *t = tmp + (size_t)(((y + k) % hh + hh) % hh) * hw;
      for (int x = 0; x < hw; x++) o[x] += t[x];
    }
    for (int x = 0; x < hw; x++) o[x] *= inv;
  }
  free(tmp);
}

btf_sim__slot_t *btf_sim__rot_acquire(btf_sim_material_t *m, int rot)
{
  pthread_mutex_lock(&m->lock);
  for (;;) {
    btf_sim__slot_t *hit = NULL, *idle = NULL;
    for (int i = 0; i < m->n_slots; i++) {
      btf_sim__slot_t *s = &m->slots[i];
      if (s->rot == rot) hit = s;
      else if (s->users == 0 && (!idle || s->rot < 0 || (idle->rot >= 0 && s->last_use < idle->last_use)))
        idle = s;
    }
    if (hit && hit->ready) {
      hit->users++;
      hit->last_use = ++m->use_clock;
      pthread_mutex_unlock(&m->lock);
      return hit;
    }
    if (!hit && idle) {
      idle->rot = rot;
      idle->ready = 0;
      idle->users = 1;
      idle->last_use = ++m->use_clock;
      size_t cnt = (size_t)m->rig.n_led * m->n_pt;
      if (!idle->shadow) idle->shadow = malloc(cnt * sizeof(float));
      if (!idle->e_nbr) idle->e_nbr = malloc(cnt * sizeof(float));
      if (!idle->shadow || !idle->e_nbr) {
        idle->rot = -1;
        idle->users = 0;
        pthread_cond_broadcast(&m->cond);
        pthread_mutex_unlock(&m->lock);
        return NULL;
      }
      pthread_mutex_unlock(&m->lock);
      table_ctx_t c = {m, idle};
      btf_parallel_for(m->rig.n_led, btf_sim__threads(), table_task, &c);
      pthread_mutex_lock(&m->lock);
      idle->ready = 1;
      pthread_cond_broadcast(&m->cond);
      pthread_mutex_unlock(&m->lock);
      return idle;
    }
    pthread_cond_wait(&m->cond, &m->lock);  /* being computed, or all slots busy */
  }
}

void btf_sim__rot_release(btf_sim_material_t *m, btf_sim__slot_t *s)
{
  pthread_mutex_lock(&m->lock);
  s->users--;
  pthread_cond_broadcast(&m->cond);
  pthread_mutex_unlock(&m->lock);
}

/* ---- one view ------------------------------------------------------------ */
/* First hit of the camera ray through texel point (u, w) on the plane
 * z = h_ref, in grid coordinates. Marched from z = h_max down in steps of
 * half a grid point, refined by linear interpolation of z - H. */
static void cast(const btf_sim_material_t *m, const double v[3], double u, double w,
                 double *gx, double *gy)
{
  double sv = hypot(v[0], v[1]);
  int ss = m->ss;
  if (sv < 1e-9 || m->h_max - m->h_min < 1e-9) {
    *gx = u * ss - 0.5;
    *gy = w * ss - 0.5;
    return;
  }
  double ex = v[0] / sv, ey = v[1] / sv, rise = v[2] / sv;  /* height per texel toward camera */
  double tau = (m->h_max - m->h_ref) / rise, tau_end = (m->h_min - m->h_ref) / rise - 1e-6;
  double dt = 0.5 / ss, prev_f = 0, prev_tau = tau;
  for (int first = 1;; first = 0, tau -= dt) {
    if (tau < tau_end) tau = tau_end;
    double x = u + ex * tau, y = w + ey * tau, z = m->h_ref + rise * tau;
    double f = z - btf_sim__height_at(m, x * ss - 0.5, y * ss - 0.5);
    if (f <= 0 || tau <= tau_end) {
      double t = tau;
      if (!first && prev_f > 0 && f <= 0) t = prev_tau + (tau - prev_tau) * prev_f / (prev_f - f);
      *gx = (u + ex * t) * ss - 0.5;
      *gy = (w + ey * t) * ss - 0.5;
      return;
    }
    prev_f = f;
    prev_tau = tau;
  }
}

/* Per pixel ray: hit point gather indices and weights, the local frame and
 * the interpolated attributes. Structure of arrays for the shading loop. */
typedef struct vws {
  int *idx;                        /* [n][4] */
  float *wt;                       /* [n][4] */
  float *frame;                    /* [n][9]: t, b, n */
  float *vl;                       /* [n][3] view in the local frame, z clamped */
  float *lam_v, *alb, *f0, *au, *av, *amb;  /* amb = 1 - V */
  float *fib;                      /* [n] yarn cover at the hit (weaves only) */
} vws_t;

static void vws_free(vws_t *w)
{
  free(w->idx);
  free(w->wt);
  free(w->frame);
  free(w->vl);
  free(w->lam_v);
  free(w->alb);
  free(w->f0);
  free(w->au);
  free(w->av);
  free(w->amb);
  free(w->fib);
}

static inline int wrapi(int i, int n) { int r = i % n; return r < 0 ? r + n : r; }

int btf_sim_render_view(btf_sim_material_t *m, int rot, int cam, float *block)
{
  const btf_rig_t *rig = &m->rig;
  if (rot < 0 || rot >= rig->n_rot || cam < 0 || cam >= rig->n_cam) return BTF_ERANGE;
  int W = rig->width, H = rig->height, ps = m->ps, np = ps * ps;
  int n_pix = W * H * np, n_tx = W * H * 3;
  vws_t ws = {0};
  ws.idx = malloc((size_t)n_pix * 4 * sizeof(int));
  ws.wt = malloc((size_t)n_pix * 4 * sizeof(float));
  ws.frame = malloc((size_t)n_pix * 9 * sizeof(float));
  ws.vl = malloc((size_t)n_pix * 3 * sizeof(float));
  ws.lam_v = malloc((size_t)n_pix * sizeof(float));
  ws.alb = malloc((size_t)n_pix * 3 * sizeof(float));
  ws.f0 = malloc((size_t)n_pix * 3 * sizeof(float));
  ws.au = malloc((size_t)n_pix * sizeof(float));
  ws.av = malloc((size_t)n_pix * sizeof(float));
  ws.amb = malloc((size_t)n_pix * sizeof(float));
  if (m->fib) ws.fib = malloc((size_t)n_pix * sizeof(float));
  if (!ws.idx || !ws.wt || !ws.frame || !ws.vl || !ws.lam_v || !ws.alb || !ws.f0 || !ws.au ||
      !ws.av || !ws.amb || (m->fib && !ws.fib)) {
    vws_free(&ws);
    return BTF_ENOMEM;
  }
  double v[3];
  btf_rig_view_dir(rig, rot, cam, v);
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      for (int j = 0; j < ps; j++)
        for (int i = 0; i < ps; i++) {
          int s = ((y * W + x) * ps + j) * ps + i;
          double gx, gy;
          cast(m, v, x + (i + 0.5) / ps, y + (j + 0.5) / ps, &gx, &gy);
          double fx = floor(gx), fy = floor(gy), tx = gx - fx, ty = gy - fy;
          int x0 = wrapi((int)fx, m->hw), y0 = wrapi((int)fy, m->hh);
          int x1 = x0 + 1 == m->hw ? 0 : x0 + 1, y1 = y0 + 1 == m->hh ? 0 : y0 + 1;
          int id[4] = {y0 * m->hw + x0, y0 * m->hw + x1, y1 * m->hw + x0, y1 * m->hw + x1};
          double wt[4] = {(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty};
          double n[3] = {0, 0, 0}, t[3] = {0, 0, 0}, a[3] = {0, 0, 0}, f[3] = {0, 0, 0};
          double au = 0, av = 0, vis = 0, fib = 0;
          for (int k = 0; k < 4; k++) {
            if (m->fib) fib += wt[k] * m->fib[id[k]];
            ws.idx[4 * s + k] = id[k];
            ws.wt[4 * s + k] = (float)wt[k];
            for (int c = 0; c < 3; c++) {
              n[c] += wt[k] * m->nrm[3 * id[k] + c];
              t[c] += wt[k] * m->tng[3 * id[k] + c];
              a[c] += wt[k] * m->alb[3 * id[k] + c];
              f[c] += wt[k] * m->f0[3 * id[k] + c];
            }
            au += wt[k] * m->au[id[k]];
            av += wt[k] * m->av[id[k]];
            vis += wt[k] * m->vis[id[k]];
          }
          double nl = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
          for (int c = 0; c < 3; c++) n[c] /= nl;
          double tn = t[0] * n[0] + t[1] * n[1] + t[2] * n[2];
          for (int c = 0; c < 3; c++) t[c] -= tn * n[c];
          double tl = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
          if (tl < 1e-6) {  /* tangents cancelled: any direction in the plane */
            t[0] = n[2]; t[1] = 0; t[2] = -n[0];
            tl = sqrt(t[0] * t[0] + t[2] * t[2]);
          }
          for (int c = 0; c < 3; c++) t[c] /= tl;
          double b[3] = {n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]};
          float *fr = ws.frame + 9 * s;
          for (int c = 0; c < 3; c++) {
            fr[c] = (float)t[c];
            fr[3 + c] = (float)b[c];
            fr[6 + c] = (float)n[c];
            ws.alb[3 * s + c] = (float)a[c];
            ws.f0[3 * s + c] = (float)f[c];
          }
          double vt = v[0] * t[0] + v[1] * t[1] + v[2] * t[2];
          double vb = v[0] * b[0] + v[1] * b[1] + v[2] * b[2];
          /* The interpolated normal may lean just past the view ray at a
           * silhouette; clamp so the lobe stays finite. */
          double vn = fmax(0.02, v[0] * n[0] + v[1] * n[1] + v[2] * n[2]);
          ws.vl[3 * s] = (float)vt;
          ws.vl[3 * s + 1] = (float)vb;
          ws.vl[3 * s + 2] = (float)vn;
          ws.lam_v[s] = (float)(0.5 * (sqrt(1 + (au * au * vt * vt + av * av * vb * vb) / (vn * vn)) - 1));
          ws.au[s] = (float)au;
          ws.av[s] = (float)av;
          ws.amb[s] = (float)(1 - vis);
          if (ws.fib) ws.fib[s] = (float)fib;
        }

  btf_sim__slot_t *slot = btf_sim__rot_acquire(m, rot);
  if (!slot) {
    vws_free(&ws);
    return BTF_ENOMEM;
  }
  const btf_sim_params_t *p = &m->p;
  double s2 = pow(p->on_sigma_deg * M_PI / 180, 2);
  const float on_a = (float)(1 - 0.5 * s2 / (s2 + 0.33)), on_b = (float)(0.45 * s2 / (s2 + 0.09));
  const float inv_pi = (float)(1 / M_PI), spec_w = (float)p->spec_weight;
  const float k_ir = (float)p->interrefl * inv_pi, floor_e = (float)p->floor_irr * inv_pi;
  const float inv_np = 1.0f / np;
  for (int led = 0; led < rig->n_led; led++) {
    double ld[3];
    btf_rig_light_dir(rig, rot, led, ld);
    const float lx = (float)ld[0], ly = (float)ld[1], lz = (float)ld[2];
    const float *sh = slot->shadow + (size_t)led * m->n_pt;
    const float *en = slot->e_nbr + (size_t)led * m->n_pt;
    float *row = block + (size_t)led * n_tx;
    for (int tx = 0; tx < W * H; tx++) {
      float acc[3] = {0, 0, 0};
      for (int s = tx * np; s < (tx + 1) * np; s++) {
        const int *id = ws.idx + 4 * s;
        const float *wt = ws.wt + 4 * s, *fr = ws.frame + 9 * s, *vl = ws.vl + 3 * s;
        const float *alb = ws.alb + 3 * s, *f0 = ws.f0 + 3 * s;
        float e_nb = wt[0] * en[id[0]] + wt[1] * en[id[1]] + wt[2] * en[id[2]] + wt[3] * en[id[3]];
        float amb = ws.amb[s] * e_nb * k_ir;
        float out[3];
        for (int c = 0; c < 3; c++) out[c] = alb[c] * (m->alb_mean[c] * amb + floor_e);
        float lt = lx * fr[0] + ly * fr[1] + lz * fr[2];
        float lb = lx * fr[3] + ly * fr[4] + lz * fr[5];
        float ln = lx * fr[6] + ly * fr[7] + lz * fr[8];
        float S = wt[0] * sh[id[0]] + wt[1] * sh[id[1]] + wt[2] * sh[id[2]] + wt[3] * sh[id[3]];
        if (ln > 0 && S > 0) {
          float vt = vl[0], vb = vl[1], vn = vl[2];
          float hx = lt + vt, hy = lb + vb, hz = ln + vn;
          float hinv = 1.0f / sqrtf(hx * hx + hy * hy + hz * hz);
          hx *= hinv; hy *= hinv; hz *= hinv;
          float au = ws.au[s], av = ws.av[s];
          float q = hx * hx / (au * au) + hy * hy / (av * av) + hz * hz;
          float D = inv_pi / (au * av * q * q);
          float lam_l = 0.5f * (sqrtf(1 + (au * au * lt * lt + av * av * lb * lb) / (ln * ln)) - 1);
          float G = 1 / (1 + lam_l + ws.lam_v[s]);
          float ldh = fmaxf(0, lt * hx + lb * hy + ln * hz), c5 = 1 - ldh;
          float fw = c5 * c5;
          fw = fw * fw * c5;
          /* f_s * cos(theta_l) = F D G / (4 cos(theta_v)) */
          float spec = spec_w * D * G / (4 * vn);
          float fr_r = 0;
          if (ws.fib && ws.fib[s] > 0) {
            /* Yarn: the fibres' own surface reflection replaces the GGX
             * lobe (it is the same dielectric interface), weighted by the
             * yarn cover at the hit; the holder keeps GGX. */
            float fw_y = ws.fib[s];
            fr_r = fw_y * spec_w * ln * btf_sim__fibre_r(m->fib_eta, m->fib_beta_rad, lt, lb, ln, vt, vb, vn);
            spec *= 1 - fw_y;
          }
          float dp = lt * vt + lb * vb;
          float diff = (on_a + on_b * fmaxf(0, dp) / fmaxf(ln, vn)) * ln * inv_pi;
          for (int c = 0; c < 3; c++) {
            float F = f0[c] + (1 - f0[c]) * fw;
            out[c] += S * (alb[c] * (1 - f0[c]) * diff + F * spec);
            if (ws.fib) out[c] += S * fr_r;
          }
        }
        acc[0] += out[0];
        acc[1] += out[1];
        acc[2] += out[2];
      }
      row[3 * tx] = acc[0] * inv_np;
      row[3 * tx + 1] = acc[1] * inv_np;
      row[3 * tx + 2] = acc[2] * inv_np;
    }
  }
  btf_sim__rot_release(m, slot);
  vws_free(&ws);
  return 0;
}

/* ---- whole BTF in memory --------------------------------------------------- */
typedef struct render_ctx {
  btf_sim_material_t *m;
  btf_data_t *out;
  int rot0;
  int rc;
} render_ctx_t;

static void render_task(void *arg, int i)
{
  render_ctx_t *c = arg;
  int n_cam = c->m->rig.n_cam, rot = c->rot0 + i / n_cam, cam = i % n_cam;
  int rc = btf_sim_render_view(c->m, rot, cam, btf_data_view(c->out, rot, cam));
  if (rc) __atomic_store_n(&c->rc, rc, __ATOMIC_RELAXED);
}

int btf_sim_render_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                          btf_data_t *out, btf_error_t *err)
{
  btf_sim_material_t *m;
  int rc = btf_sim_material_new_params(rig, p, &m, err);
  if (rc) return rc;
  char name[BTF_NAME_MAX];
  snprintf(name, sizeof name, "%s-%016llx", p->cls, (unsigned long long)p->seed);
  if (btf_data_alloc(out, rig, name)) {
    btf_sim_material_free(m);
    return btf_error_set(err, BTF_ENOMEM, "sim: cannot allocate %d x %d BTF",
                         btf_rig_n_lv(rig), btf_rig_n_tx(rig));
  }
  out->provenance_json = btf_sim_material_json(m);
  /* Rotations in groups that fit the table slots: tables first (parallel
   * over LEDs inside acquire), then every view of the group in parallel. */
  render_ctx_t c = {m, out, 0, 0};
  for (int r0 = 0; r0 < rig->n_rot && !c.rc; r0 += m->n_slots) {
    int r1 = r0 + m->n_slots > rig->n_rot ? rig->n_rot : r0 + m->n_slots;
    btf_sim__slot_t *held[64];
    int nh = 0;
    for (int r = r0; r < r1 && nh < 64; r++) {
      btf_sim__slot_t *s = btf_sim__rot_acquire(m, r);
      if (!s) { c.rc = BTF_ENOMEM; break; }
      held[nh++] = s;
    }
    c.rot0 = r0;
    if (!c.rc) btf_parallel_for((r1 - r0) * rig->n_cam, btf_sim__threads(), render_task, &c);
    for (int k = 0; k < nh; k++) btf_sim__rot_release(m, held[k]);
  }
  btf_sim_material_free(m);
  if (c.rc) {
    btf_data_free(out);
    return btf_error_set(err, c.rc, "sim: rendering failed: %s", btf_strerror(c.rc));
  }
  return 0;
}

int btf_sim_render(const btf_rig_t *rig, const char *cls, uint64_t seed, btf_data_t *out,
                   btf_error_t *err)
{
  btf_sim_params_t p;
  int rc = btf_sim_params_draw(cls, seed, &p, err);
  return rc ? rc : btf_sim_render_params(rig, &p, out, err);
}
