/* simscan.c — a simulated sample through a schedule, and the estimate's
 * calibration (model in simscan.h). Precision: the per-camera truth sums
 * are float64, images float32 as everywhere. Cost per sample: n_lit *
 * n_cam * n_tx multiply-adds per step for the truth, one Poisson and one
 * normal deviate per exposure and pixel; the fit is the final fit's (at
 * `small`, about 12 s with its posterior) and the held-out check's (one
 * MAP fit more). */
#include "simscan/simscan.h"
#include "sim/sim.h"
#include "patterns/plan.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Sum over the lit LEDs of rows (rot, cam, led) of B for every camera:
 * out is n_cam x n_tx. */
static void pattern_image(const btf_rig_t *rig, const float *B, const float *P, int rot,
                          double *acc, float *out)
{
  int n_tx = btf_rig_n_tx(rig);
  for (int cam = 0; cam < rig->n_cam; cam++) {
    memset(acc, 0, sizeof(double) * n_tx);
    for (int led = 0; led < rig->n_led; led++) {
      if (P[led] == 0) continue;
      const float *row = B + (size_t)btf_rig_lv(rig, rot, cam, led) * n_tx;
      double w = P[led];
      for (int j = 0; j < n_tx; j++) acc[j] += w * row[j];
    }
    for (int j = 0; j < n_tx; j++) out[(size_t)cam * n_tx + j] = (float)acc[j];
  }
}

/* splitmix64 finaliser: decorrelates the per-frame seeds. */
static uint64_t mix64(uint64_t z)
{
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/* FNV-1a from a basis one digit short of the standard one: kept, since
 * every calibration's noise seeds derive from it */
static uint64_t str_hash(const char *s) { return btf_fnv1a(1469598103934665603ULL, s, strlen(s)); }

int btf_simscan_capture(const btf_rig_t *rig, const btf_cam_model_t *cam,
                        const btf_expo_opts_t *eo, const btf_data_t *truth, btf_schedule_t *sch,
                        uint64_t seed, int noise_free, float *Y, uint8_t *mask,
                        long *n_retakes, btf_error_t *err)
{
  if (truth->n_lv != btf_rig_n_lv(rig) || truth->n_tx != btf_rig_n_tx(rig) ||
      sch->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "capture: BTF or schedule does not fit the rig");
  int n_tx = truth->n_tx, n_cam = rig->n_cam;
  size_t n = (size_t)n_cam * n_tx;
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(cam, &nz);
  btf_expo_t ex;
  int rc = btf_expo_init(&ex, cam, eo, err);
  if (rc) return rc;
  float *img = malloc(sizeof(float) * n);
  double *acc = malloc(sizeof(double) * n_tx);
  uint16_t *raw = malloc(sizeof(uint16_t) * (size_t)n_cam * BTF_EXPO_MAX_EXP * n_tx);
  uint8_t *flags = malloc(n);
  btf_sim_rng_t *rng = malloc(sizeof *rng * n_cam);
  if (!img || !acc || !raw || !flags || !rng) {
    rc = btf_error_set(err, BTF_ENOMEM, "capture: out of memory");
    goto out;
  }
  uint64_t code_h = str_hash(sch->code_name);
  if (n_retakes) *n_retakes = 0;
  for (int k = 0; k < sch->n_steps && !rc; k++) {
    btf_sched_step_t *st = &sch->steps[k];
    /* the executor's plan: the bracket from the step's prediction and the
     * gains metered so far, written back into the step */
    if ((rc = btf_expo_bracket(&ex, st->pred_max, st->pred_low, st->exposures_s, st->n_exp,
                               st->exposures_s, &st->n_exp, err)))
      break;
    pattern_image(rig, truth->m, sch->P + (size_t)st->pat * sch->n_led, st->rot, acc, img);
    for (int c = 0; c < n_cam; c++)
      btf_sim_rng_seed(&rng[c], mix64(seed ^ mix64(code_h ^ mix64(((uint64_t)st->rot << 40) ^
                                                                  ((uint64_t)st->pat << 16) ^
                                                                  (uint64_t)c))));
    int taken = 0;
    for (;;) {
      for (int c = 0; c < n_cam && !rc; c++)
        for (int e = taken; e < st->n_exp && !rc; e++)
          rc = btf_cam_expose(cam, img + (size_t)c * n_tx, n_tx, st->exposures_s[e],
                              noise_free ? NULL : &rng[c],
                              raw + ((size_t)c * BTF_EXPO_MAX_EXP + e) * n_tx, NULL, err);
      taken = st->n_exp;
      for (int c = 0; c < n_cam && !rc; c++) {
        size_t row = (size_t)k * n_cam + c;
        rc = btf_hdr_merge(&nz, st->n_exp, st->exposures_s,
                           raw + (size_t)c * BTF_EXPO_MAX_EXP * n_tx, n_tx, Y + row * n_tx,
                           NULL, flags + (size_t)c * n_tx, err);
      }
      if (rc) break;
      /* the executor's retake rule: one more, shorter exposure while too
       * much of the step is saturated; charged in the step's rig time */
      if (!btf_expo_retake(&ex, btf_expo_saturated(flags, n), n, st->exposures_s, &st->n_exp))
        break;
      if (n_retakes) (*n_retakes)++;
    }
    if (rc) break;
    for (size_t i = 0; i < n; i++)
      mask[(size_t)k * n + i] = flags[i] != BTF_HDR_SATURATED;
    rc = btf_expo_meter(&ex, st->pred_max, st->pred_low, Y + (size_t)k * n, n, err);
  }
out:
  free(img);
  free(acc);
  free(raw);
  free(flags);
  free(rng);
  btf_expo_free(&ex);
  return rc;
}

float *btf_simscan_noise(const btf_cam_model_t *cam, const btf_schedule_t *sch, int n_cam)
{
  float *nz = malloc(sizeof(float) * ((size_t)sch->n_steps * n_cam + 1));
  if (!nz) return NULL;
  btf_hdr_noise_t h;
  btf_cam_hdr_noise(cam, &h);
  for (int k = 0; k < sch->n_steps; k++) {
    const double sd = btf_hdr_zero_sd(&h, sch->steps[k].n_exp, sch->steps[k].exposures_s);
    for (int c = 0; c < n_cam; c++) nz[(size_t)k * n_cam + c] = isfinite(sd) ? (float)sd : 0.f;
  }
  return nz;
}

int btf_simscan_logfit(const btf_rig_t *rig, const btf_cam_model_t *cam,
                       const btf_logbasis_t *lb, const btf_logfit_opts_t *fo,
                       const btf_schedule_t *sch, const float *Y, const uint8_t *mask,
                       const btf_data_t *truth, btf_factor_t *F, btf_simscan_fit_t *out,
                       btf_error_t *err)
{
  const int n_lv = btf_rig_n_lv(rig), n_tx = btf_rig_n_tx(rig);
  const size_t nx = (size_t)n_lv * n_tx;
  btf_logmux_rows_t rows = {0};
  btf_factor_t own = {0};
  btf_logresult_t lr = {0};
  if (!F) F = &own;
  float *xh = btf_alloc(sizeof(float) * (nx ? nx : 1));
  int rc = xh ? 0 : btf_error_set(err, BTF_ENOMEM, "simulated scan: out of memory"), have_lr = 0;
  memset(out, 0, sizeof *out);
  if (!rc) rc = btf_sched_logmux_rows(sch, rig, NULL, sch->n_steps, &rows, err);
  float *nz = !rc && cam ? btf_simscan_noise(cam, sch, rig->n_cam) : NULL;
  if (!rc && cam && !nz) rc = btf_error_set(err, BTF_ENOMEM, "simulated scan: out of memory");
  rows.noise = nz;
  if (!rc) rc = btf_logmux_result(lb, rig, &rows, Y, mask, fo, NULL, F, &out->info, err);
  if (!rc) {
    rc = btf_logresult_from_factor(F, &lr, err);
    have_lr = rc == 1;
    rc = rc == 1 ? 0 : rc < 0 ? rc : btf_error_set(err, BTF_EFORMAT, "not a log result");
  }
  if (!rc) rc = btf_logresult_rows(F, &lr, 0, n_lv, xh, err);
  if (!rc) rc = btf_metrics_compute(truth->m, xh, nx, &out->m);
  if (!rc)
    rc = btf_logmux_heldout(lb, rig, &rows, rig->n_cam, Y, mask, n_tx, fo->lambda, 5, &out->ho,
                            err);
  if (have_lr) btf_logresult_free(&lr);
  btf_factor_free(&own);
  btf_sched_logmux_rows_free(&rows);
  free(nz);
  btf_free(xh);
  return rc;
}

/* Calibration sample k (0: the reference itself) into *B. */
static int cal_sample(int k, const btf_rig_t *rig, const btf_data_t *ref, const char *ref_class,
                      uint64_t class_seed, btf_data_t *B, btf_error_t *err)
{
  if (k == 1 || k == 2) {
    static const char *const classes[] = {"leather", "fabric", "metal"};
    const char *cls = NULL;
    for (int i = 0, seen = 0; i < 3 && !cls; i++)
      if (strcmp(classes[i], ref_class ? ref_class : "leather") && ++seen == k) cls = classes[i];
    return btf_sim_render(rig, cls, btf_sim_sample_seed(cls, class_seed, 1), B, err);
  }
  char name[80];
  snprintf(name, sizeof name, k ? "%.60s /100" : "%.60s", ref->name);
  int rc = btf_data_alloc(B, rig, name);
  if (rc) return btf_error_set(err, rc, "calibration: out of memory");
  const double scale = k ? 0.01 : 1;
  for (size_t i = 0; i < (size_t)B->n_lv * B->n_tx; i++) B->m[i] = (float)(ref->m[i] * scale);
  return 0;
}

int btf_simscan_cut_steps(const btf_simscan_cut_t *cut, const btf_schedule_t *captured,
                          int *n_steps, btf_error_t *err)
{
  const int n = captured->n_steps;
  *n_steps = n;
  if (!cut || n < 1) return 0;
  double *end_s = malloc(sizeof(double) * (size_t)n), total;
  if (!end_s) return btf_error_set(err, BTF_ENOMEM, "budget cut: out of memory");
  int rc = btf_plan_schedule_time(&cut->timing, captured, end_s, &total, err);
  if (!rc)
    while (*n_steps > cut->n_min && *n_steps > 1 && end_s[*n_steps - 1] > cut->budget_s)
      (*n_steps)--;
  free(end_s);
  return rc;
}

/* k inserted into the ascending list pk (of *n, room for cap) unless there */
static void add_prefix(int *pk, int *n, int cap, int k)
{
  int i = 0;
  while (i < *n && pk[i] < k) i++;
  if ((i < *n && pk[i] == k) || *n >= cap) return;
  memmove(pk + i + 1, pk + i, sizeof *pk * (size_t)(*n - i));
  pk[i] = k;
  (*n)++;
}

int btf_simscan_calibrate(const btf_rig_t *rig, const btf_cam_model_t *cam,
                          const btf_expo_opts_t *eo, const btf_logbasis_t *lb,
                          const btf_logfit_opts_t *fo, const btf_schedule_t *sched,
                          const btf_simscan_cut_t *cut, const btf_data_t *ref,
                          const char *ref_class, uint64_t class_seed, uint64_t noise_seed,
                          int noise_free, btf_logest_t *est, btf_simscan_point_t *pts,
                          btf_error_t *err)
{
  enum { N = BTF_SIMSCAN_NCAL + 1, MAX_PK = BTF_SIMSCAN_PREFIXES + 2 };
  const int nc = rig->n_cam, n_tx = btf_rig_n_tx(rig);
  const size_t ny = (size_t)sched->n_steps * nc * n_tx;
  btf_schedule_t s = *sched;
  s.steps = malloc(sizeof *s.steps * (size_t)(s.n_steps ? s.n_steps : 1));
  float *Y = malloc(sizeof(float) * (ny ? ny : 1));
  uint8_t *mk = malloc(ny ? ny : 1);
  double r[N], e[N], ae[N], ar[N];
  int kept[N];
  /* the reference's prefixes: from the first that gives d rows (and 5
   * steps, btfd's live rule) to the step before the last, at most
   * BTF_SIMSCAN_PREFIXES of them evenly spaced; with a cut also where the
   * default schedule ends and where the reference's own scan is cut */
  int pk[MAX_PK], n_pk = 0;
  double pe[MAX_PK], pr[MAX_PK];
  const int k0 = btf_logest_min_steps(lb->d, nc), k1 = sched->n_steps - 1;
  for (int i = 0; k0 <= k1 && i < BTF_SIMSCAN_PREFIXES; i++) {
    const int k = BTF_SIMSCAN_PREFIXES == 1 || k1 == k0
                      ? k0
                      : k0 + (int)lround((double)i * (k1 - k0) / (BTF_SIMSCAN_PREFIXES - 1));
    if (!n_pk || k > pk[n_pk - 1]) pk[n_pk++] = k;
  }
  int rc = !s.steps || !Y || !mk ? btf_error_set(err, BTF_ENOMEM, "calibration: out of memory")
                                 : 0;
  for (int k = 0; k < N && !rc; k++) {
    btf_data_t B = {0};
    btf_simscan_fit_t fit;
    long ret = 0;
    /* each sample from the schedule as planned: the capture writes the
     * exposures it took into the steps */
    memcpy(s.steps, sched->steps, sizeof *s.steps * (size_t)sched->n_steps);
    s.n_steps = sched->n_steps;
    rc = cal_sample(k, rig, ref, ref_class, class_seed, &B, err);
    if (!rc)
      rc = btf_simscan_capture(rig, cam, eo, &B, &s, noise_seed ^ (0x5ca1ab1eULL * (k + 1)),
                               noise_free, Y, mk, &ret, err);
    if (!rc) rc = btf_simscan_cut_steps(cut, &s, &kept[k], err);
    const btf_cam_model_t *fc = noise_free ? NULL : cam;
    /* the reference's full scan is the model's anchor; its prefixes, the
     * cut's among them, are fitted below */
    if (!rc && k == 0 && cut && kept[0] >= k0 && kept[0] < sched->n_steps) {
      add_prefix(pk, &n_pk, MAX_PK, kept[0]);
      if (cut->n_min >= k0 && cut->n_min < sched->n_steps)
        add_prefix(pk, &n_pk, MAX_PK, cut->n_min);
    }
    btf_schedule_t fs = s;
    if (k) fs.n_steps = kept[k];
    if (!rc) rc = btf_simscan_logfit(rig, fc, lb, fo, &fs, Y, mk, &B, NULL, &fit, err);
    for (int i = 0; !rc && k == 0 && i < n_pk; i++) {
      btf_schedule_t p = s;
      p.n_steps = pk[i];
      btf_simscan_fit_t pf;
      rc = btf_simscan_logfit(rig, fc, lb, fo, &p, Y, mk, &B, NULL, &pf, err);
      pe[i] = pf.m.log_rmse, pr[i] = pf.ho.frame_log_rmse;
    }
    if (!rc) {
      r[k] = fit.ho.frame_log_rmse, e[k] = fit.m.log_rmse;
      if (pts) {
        snprintf(pts[k].name, sizeof pts[k].name, "%s", B.name);
        pts[k].r = r[k], pts[k].e = e[k], pts[k].retakes = ret;
        pts[k].steps = k ? kept[k] : sched->n_steps;
      }
    }
    btf_data_free(&B);
  }
  /* the prefix table, then each calibration sample against the reference
   * at its own step count */
  btf_logest_t tab;
  memset(&tab, 0, sizeof tab);
  for (int i = 0; !rc && i < n_pk; i++)
    /* a prefix whose check has no residual (too few steps held) is left
     * out: the interpolation then spans it */
    if (pr[i] > 0 && isfinite(pr[i]) && pe[i] > 0 && isfinite(pe[i])) {
      tab.k[tab.n_k] = pk[i], tab.e0k[tab.n_k] = pe[i], tab.r0k[tab.n_k] = pr[i];
      tab.n_k++;
    }
  if (!rc) {
    tab.k[tab.n_k] = sched->n_steps, tab.e0k[tab.n_k] = e[0], tab.r0k[tab.n_k] = r[0];
    tab.n_k++;
    tab.e0 = e[0], tab.r0 = r[0];
    /* with a cut, a sample the budget left at the default's steps (a dark
     * one) is not a point of this schedule's slope: btfd reads such a scan
     * with the default schedule's calibration (solver.h btf_logest_pick).
     * Unless every sample was left there. */
    int beyond = 0;
    for (int k = 1; k < N; k++) beyond += !cut || kept[k] > cut->n_min;
    for (int k = 1; k < N; k++) {
      const btf_logest_t at = btf_logest_at(&tab, kept[k]);
      const int use = !beyond || !cut || kept[k] > cut->n_min;
      ae[k] = use ? at.e0 : NAN, ar[k] = use ? at.r0 : NAN;
    }
    rc = btf_logest_fit_anchored(e[0], r[0], r + 1, e + 1, ae + 1, ar + 1, N - 1, est, err);
  }
  if (!rc) {
    est->n_k = tab.n_k;
    memcpy(est->k, tab.k, sizeof tab.k);
    memcpy(est->e0k, tab.e0k, sizeof tab.e0k);
    memcpy(est->r0k, tab.r0k, sizeof tab.r0k);
  }
  free(s.steps), free(Y), free(mk);
  return rc;
}
