/* solver-thread.c — the solver thread of a scan: the bounded queue between
 * the executor and it, the online accumulator (solver/online.c), the
 * running error estimate, the live calibrated estimate (live_estimate),
 * early stop, preview.png and the final solve.
 *
 * Queue. A ring of q_cap item pointers under s->mu. A live frame that finds
 * the ring full waits at most btfd_scan__queue_grace_s (5 s: the rig idles
 * with the frame in hand, which loses nothing; it covers a solver hiccup
 * and a simulated rig with time_scale 0, which outruns any solver). If the
 * ring is still full it is refused (BTF_EBUSY, queue_overflows counted) and
 * the executor fails the scan: the frame is already spooled and recorded,
 * so nothing is lost and a resume replays it, but it is never skipped. The
 * solver thread never leaves before the end marker: if a frame fails in the
 * solver it records the failure, tells the executor (solver_failed), and
 * keeps popping (and freeing) items so the executor can never block on a
 * dead consumer.
 *
 * Running estimate. For each frame f after the first, the current preview
 * V_p predicts f's images from its rows of A before f is folded in
 * (btf_online_predict: relative RMS residual over valid entries, every
 * predict_stride-th column). That residual (status.running_err) measures the
 * preview on data it has not seen. Early stop looks at a smoothed value,
 * the mean of the last ES_WINDOW residuals, and only once the frames give
 * at least d rows (before that the system is underdetermined and a low
 * residual can be luck):
 *   target:  smoothed <= target_err;
 *   plateau: |smoothed_i - smoothed_{i-plateau_steps}| / smoothed_{i-plateau_steps}
 *            < plateau_rel, i.e. more frames stopped improving the prediction:
 *            it has reached the floor set by the camera noise and the basis.
 * The reason names the frame count, the estimate and, for the plateau, the
 * predicted noise floor (RMS relative noise of the HDR merge).
 *
 * Masks. The preview (plain Eq. 6 from the online G, H) masks only
 * saturated entries (a lower bound, not a measurement); a BTF_HDR_DARK
 * entry is the merge's unbiased estimate and goes in as it is, since every
 * masked entry costs its column a d x d system per preview (online.c: at
 * `paper`, 358 Mflop each, tens of seconds per preview with the shadows'
 * dark entries masked).
 *
 * The final solve runs on frames this thread keeps (rows of A, images, the
 * schedule step of each, and the same saturation-only mask). With a log
 * basis (spec.log_basis_path; final_fit = log, the default) it is the log
 * fit of solver/logresult.c, exactly what `btf reconstruct --log-basis`
 * computes from the spooled frames (test-api-finalfit: 9e-8 apart at
 * `tiny`), non-finite values also masked, and result.exr is a log-model
 * result; at `tiny` it gave mean relative error 0.99 and log-RMSE 0.228
 * where the relative solve of the same frames gave 6.56 and 0.463, on the
 * demo's scan at `small` 1.71 / 0.238 against 7.15 / 0.607. Without one it
 * is the product's RELATIVE solve (btf_recon_opts_product, lambda 0.01 when
 * it leaves lambda to be chosen) by btf_recon_solve, with the mask `btf
 * reconstruct` uses: the relative
 * weights are 1/max(y, eps), so a dark entry's weight is bounded, and
 * leaving dark entries out leaves the shadowed rows unconstrained -- on
 * the complete single-LED schedule at `tiny` masking them gave mean
 * relative error 5.8 against the projection's 0.11, keeping them matched
 * it to 0.1%). At `tiny` with planned brackets no entry is dark or
 * saturated; at `paper` masking only saturation took the preview from
 * ~25 s to the time bench-scan reports.
 *
 * Previews are refreshed every preview_every frames, a function of the sizes
 * only (d^2 n_tx <= 2^30: every frame; else every 8, the online flush; a
 * preview costs 2 d^2 n_tx flops, 100 Gflop at `paper`). A refresh that
 * falls due while the queue is at least half full is deferred until it is
 * not: frames are never dropped, previews are (the prediction then uses an
 * older preview, which is still a prediction of unseen data). So while the
 * solver keeps up, a scan's sequence of estimates does not depend on thread
 * timing; behind, it does. Neither touches the result: the final solve is
 * a batch solve of the kept frames, and a resumed scan folds the
 * same frames in the same order as an uninterrupted one (equal to float
 * tolerance, bit-identical in the tests).
 *
 * preview.png: the preview BTF U_row V_p under a few light directions of
 * one view (rotation 0, the middle camera; preview.h's grid), each cell
 * labelled with its LED, the picture titled with the step, the rig time and
 * the live estimate. It is written at most once a second (the picture's
 * write fsyncs twice) and once at the end, from the result.
 */
#include "daemon/scan-private.h"
#include "daemon/preview.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define ES_WINDOW 3
#define PNG_PERIOD_S 1.0

double btfd_scan__test_solver_delay_s = 0;
double btfd_scan__queue_grace_s = 5.0;

void btfd_item_free(btfd_item_t *it)
{
  if (!it)
    return;
  btf_frame_free(&it->fr);
  free(it);
}

int btfd_queue_push(btfd_scan_t *s, btfd_item_t *it, int wait)
{
  pthread_mutex_lock(&s->mu);
  struct timespec deadline;
  int have_deadline = 0;
  const double t0 = btf_now_s();
  while (s->q_len == s->q_cap) {
    if (!wait) {
      if (!have_deadline) {
        clock_gettime(CLOCK_REALTIME, &deadline);
        double g = btfd_scan__queue_grace_s > 0 ? btfd_scan__queue_grace_s : 0;
        deadline.tv_sec += (time_t)g;
        deadline.tv_nsec += (long)((g - (time_t)g) * 1e9);
        if (deadline.tv_nsec >= 1000000000L)
          deadline.tv_sec++, deadline.tv_nsec -= 1000000000L;
        have_deadline = 1;
      }
      if (pthread_cond_timedwait(&s->cv, &s->mu, &deadline) == ETIMEDOUT &&
          s->q_len == s->q_cap) {
        s->st.queue_overflows++;
        s->tm.queue_wait_s += btf_now_s() - t0;
        pthread_mutex_unlock(&s->mu);
        return BTF_EBUSY;
      }
      continue;
    }
    pthread_cond_wait(&s->cv, &s->mu);
  }
  if (have_deadline)
    s->tm.queue_wait_s += btf_now_s() - t0;
  s->q[(s->q_head + s->q_len) % s->q_cap] = it;
  s->q_len++;
  s->st.queue_depth = s->q_len;
  if (s->q_len > s->st.queue_high)
    s->st.queue_high = s->q_len;
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
  return 0;
}

static btfd_item_t *pop(btfd_scan_t *s)
{
  pthread_mutex_lock(&s->mu);
  while (!s->q_len)
    pthread_cond_wait(&s->cv, &s->mu);
  btfd_item_t *it = s->q[s->q_head];
  s->q_head = (s->q_head + 1) % s->q_cap;
  s->q_len--;
  s->st.queue_depth = s->q_len;
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
  return it;
}

typedef struct solver_ctx {
  btfd_scan_t *s;
  btf_online_t *on;
  btf_recon_opts_t ro;
  float *a;                    /* n_cam x d rows of the current frame */
  uint8_t *mask;               /* n_cam x n_tx */
  float *Vp;                   /* preview d x n_tx */
  int preview_every;
  int preview_due;             /* a refresh is owed (deferred while the queue is half full) */
  long previews_deferred;
  long n_added;
  double *errs;                /* predicted residuals, one per frame after the first */
  int n_err, cap_err;
  /* running_err.tsv in the scan directory: each step's predicted residual
   * as first computed, so a resumed scan's replay reuses it (err_log, top) */
  FILE *err_log;
  double *rec_err;             /* rec_n (the schedule's room, s->n_cap); NaN: none recorded */
  int rec_n;
  uint64_t *rec_sum;           /* the frame checksum each was recorded for */
  double noise_sum;            /* sum of noise_rel of live frames */
  int noise_n;
  int failed;
  /* kept frames for the final RELATIVE solve (btf_recon_solve): rows of A,
   * images and the saturation mask, n_keep rows */
  float *KA, *KY;
  uint8_t *KM;
  float *KN;                   /* each kept row's noise floor (btf_frame_t.noise_sd) */
  long n_keep, cap_keep;
  int *steps;                  /* the schedule step of each kept frame (the log fit's rows) */
  int *dead_steps;             /* n_cam: steps whose image of that camera read dark (dead_images) */
  double t_png;                /* wall time of the last preview.png */
  /* the live estimate (live_estimate): when the last check ended, what it
   * cost per texel, and the step count it last ran at */
  double t_est_end, est_cost_s, est_per_texel_s;
  long est_at;
} solver_ctx_t;

static void fail(solver_ctx_t *c, const btf_error_t *err, const char *what)
{
  btfd_scan_t *s = c->s;
  c->failed = 1;
  pthread_mutex_lock(&s->mu);
  if (!s->solver_failed) {
    s->solver_failed = 1;
    snprintf(s->solver_msg, sizeof s->solver_msg, "solver: %s: %.200s", what,
             err && err->msg[0] ? err->msg : "failed");
  }
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
  BTF_ERR("scan", "%s: solver: %s: %s", s->spec.id, what, err ? err->msg : "");
}

static double smoothed(const solver_ctx_t *c, int upto)
{
  /* mean of errs[upto - ES_WINDOW + 1 .. upto] */
  double acc = 0;
  for (int i = upto - ES_WINDOW + 1; i <= upto; i++)
    acc += c->errs[i];
  return acc / ES_WINDOW;
}

/* Early-stop verdict after the latest residual; sets the reason under mu. */
static void early_stop_check(solver_ctx_t *c)
{
  btfd_scan_t *s = c->s;
  const btfd_scan_spec_t *sp = &s->spec;
  if (!sp->early_stop || c->n_err < ES_WINDOW || c->n_added * s->n_cam < s->d)
    return;
  int i = c->n_err - 1;
  double e = smoothed(c, i);
  char reason[128] = "";
  if (!(sp->target_log_rmse > 0) && !(sp->stop_gain > 0) && sp->target_err > 0 &&
      e <= sp->target_err) {
    snprintf(reason, sizeof reason, "target error reached (%.4g <= %.4g after %ld steps)", e,
             sp->target_err, c->n_added);
  } else if (sp->plateau_steps > 0 && sp->plateau_rel > 0 &&
             i - sp->plateau_steps >= ES_WINDOW - 1) {
    double e0 = smoothed(c, i - sp->plateau_steps);
    if (e0 > 0 && fabs(e - e0) / e0 < sp->plateau_rel) {
      double nf = c->noise_n ? c->noise_sum / c->noise_n : NAN;
      snprintf(reason, sizeof reason,
               "error levelled off at %.4g (noise floor %.3g) after %ld steps", e, nf,
               c->n_added);
    }
  }
  if (!reason[0])
    return;
  pthread_mutex_lock(&s->mu);
  if (!s->early_stop_hit) {
    s->early_stop_hit = 1;
    snprintf(s->early_reason, sizeof s->early_reason, "%s", reason);
  }
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
}

/* The preview's cells (preview.h): rotation 0, the middle camera, the LEDs
 * btfd_preview_leds picks; lv[k] their rows, label[k] their names. */
static int preview_cells(const btfd_scan_t *s, int *lv, char (*label)[48])
{
  const btf_rig_t *g = s->geom;
  int leds[BTFD_PREVIEW_MAX];
  const int n = btfd_preview_leds(g, leds, BTFD_PREVIEW_MAX);
  for (int k = 0; k < n; k++) {
    lv[k] = btf_rig_lv(g, 0, g->n_cam / 2, leds[k]);
    /* the angle from the zenith, as the console's dome map shows it */
    snprintf(label[k], sizeof label[k], "LED %d, %.0f\u00b0", leds[k],
             btf_rig_led_incl(g, leds[k]) * 180 / M_PI);
  }
  return n;
}

/* preview.png of the cells' images img[k] (n_tx each), titled with the
 * scan's progress and estimate as the status has them now */
static int write_png(solver_ctx_t *c, int n, float *const *img, char (*label)[48], int final,
                     btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  pthread_mutex_lock(&s->mu);
  const btfd_scan_status_t st = s->st;
  pthread_mutex_unlock(&s->mu);
  char title[200], sub[200], clk[32];
  btf_fmt_clock(clk, sizeof clk, st.rig_elapsed_s);
  if (final)
    snprintf(title, sizeof title, "%s: the result, %d steps, rig time %s", s->spec.id,
             st.steps_done, clk);
  else
    snprintf(title, sizeof title, "%s: step %d of %d, rig time %s", s->spec.id, st.steps_done,
             st.steps_total, clk);
  char est[96];
  if (isfinite(st.est_log_rmse))
    snprintf(est, sizeof est, "estimated log-RMSE %.3g (%s %d steps)", st.est_log_rmse,
             st.est_final ? "the result's, on" : "on", st.est_steps);
  else
    snprintf(est, sizeof est, "no estimate yet");
  snprintf(sub, sizeof sub, "%s; rotation 0, camera %d", est, s->geom->n_cam / 2);
  const char *lab[BTFD_PREVIEW_MAX];
  for (int k = 0; k < n; k++) lab[k] = label[k];
  char path[1200];
  snprintf(path, sizeof path, "%s/preview.png", s->spec.scan_dir);
  return btfd_preview_write(path, s->geom->width, s->geom->height, n,
                            (const float *const *)img, lab, title, sub, err);
}

static int write_preview(solver_ctx_t *c, int final, btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  const int d = s->d, n = s->n_tx;
  int lv[BTFD_PREVIEW_MAX];
  char label[BTFD_PREVIEW_MAX][48];
  const int nc = preview_cells(s, lv, label);
  float *img[BTFD_PREVIEW_MAX] = {0};
  int rc = 0;
  for (int q = 0; q < nc && !rc; q++) {
    if (!(img[q] = calloc(n, sizeof(float)))) {
      rc = btf_error_set(err, BTF_ENOMEM, "preview: out of memory");
      break;
    }
    const float *u = s->basis.U + (size_t)lv[q] * d;
    for (int k = 0; k < d; k++) {
      const float *vk = c->Vp + (size_t)k * n;
      const float uk = u[k];
      for (int j = 0; j < n; j++) img[q][j] += uk * vk[j];
    }
  }
  if (!rc) rc = write_png(c, nc, img, label, final, err);
  for (int q = 0; q < nc; q++) free(img[q]);
  return rc;
}

/* The live estimate: the final fit's held-out check (btf_logmux_heldout,
 * every 5th step) on the frames so far, through the schedule's calibrated
 * estimate (spec.est), so the number a scan shows while it runs is the
 * one its result will carry, on fewer frames. It runs only once the frames
 * give d rows, only with the queue empty, and at most a third of the
 * solver's wall time; it fits a strided subset of the texels sized to take
 * about EST_BUDGET_S (at least EST_MIN_TEXELS; the final check fits every
 * texel), since a check of every texel costs a final fit (12 s at
 * `small`). It never holds a frame back: the queue's grace (5 s) is far
 * above the budget. A check that fails is logged and skipped: the estimate
 * is a report, not the scan. */
/* btf_sched_logmux_rows on the schedule as it stands: a class switch
 * (executor.c) changes n_steps under mu while this thread reads the steps
 * of frames it has, which the switch never touches */
static btf_schedule_t sched_view(btfd_scan_t *s)
{
  pthread_mutex_lock(&s->mu);
  const btf_schedule_t view = s->sched;
  pthread_mutex_unlock(&s->mu);
  return view;
}
static int sched_rows(btfd_scan_t *s, const btf_rig_t *rig, const int *steps, int n,
                      btf_logmux_rows_t *rows, btf_error_t *err)
{
  const btf_schedule_t view = sched_view(s);
  return btf_sched_logmux_rows(&view, rig, steps, n, rows, err);
}

/* The kept frames on n_sub texels, evenly strided (the live checks fit a
 * subset: a statistic), with the final fit's mask (saturation, and no
 * non-finite value). *Y and *mk are allocated here. */
static int texel_subset(const solver_ctx_t *c, int n_sub, float **Y, uint8_t **mk,
                        btf_error_t *err)
{
  const int n_tx = c->s->n_tx;
  const size_t ne = (size_t)c->n_keep * n_sub;
  *Y = malloc(sizeof(float) * (ne ? ne : 1));
  *mk = malloc(ne ? ne : 1);
  if (!*Y || !*mk) {
    free(*Y), free(*mk);
    *Y = NULL, *mk = NULL;
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  }
  for (long r = 0; r < c->n_keep; r++)
    for (int i = 0; i < n_sub; i++) {
      const size_t j = (size_t)((double)i * n_tx / n_sub), src = (size_t)r * n_tx + j;
      (*Y)[(size_t)r * n_sub + i] = c->KY[src];
      (*mk)[(size_t)r * n_sub + i] = c->KM[src] && isfinite(c->KY[src]);
    }
  return 0;
}

/* The live checks' inputs: the kept frames on n_sub texels and the rows of
 * the steps they came from, with each reading's noise floor. */
static int subset_rows(const solver_ctx_t *c, int n_sub, float **Y, uint8_t **mk,
                       btf_logmux_rows_t *rows, btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  int rc = texel_subset(c, n_sub, Y, mk, err);
  if (!rc) rc = sched_rows(s, s->geom, c->steps, (int)(c->n_keep / s->n_cam), rows, err);
  rows->noise = c->KN;
  return rc;
}

/* The estimate's calibration for a result of n_steps steps (solver.h
 * btf_logest_pick): the fallback union's once one of its added steps is
 * in, the default schedule's until then. */
static const btf_logest_t *est_for(btfd_scan_t *s, long n_steps)
{
  pthread_mutex_lock(&s->mu);
  const int extended = s->fb_extend;
  pthread_mutex_unlock(&s->mu);
  return btf_logest_pick(&s->spec.est, extended ? &s->spec.fallback_est : NULL, (int)n_steps,
                         s->fb_from);
}

#define EST_BUDGET_S 0.5
#define EST_MIN_TEXELS 16
static void live_estimate(solver_ctx_t *c)
{
  btfd_scan_t *s = c->s;
  const int nc = s->n_cam, n_tx = s->n_tx;
  const long n_steps = c->n_keep / nc;
  if (!s->logb.d || !(s->spec.est.e0 > 0) || n_steps < btf_logest_min_steps(s->d, nc) ||
      n_steps == c->est_at)
    return;
  const double now = btf_now_s();
  pthread_mutex_lock(&s->mu);
  const int idle = s->q_len == 0;
  pthread_mutex_unlock(&s->mu);
  if (!idle || (c->est_at && now - c->t_est_end < 2 * c->est_cost_s))
    return;
  int n_sub = c->est_per_texel_s > 0 ? (int)(EST_BUDGET_S / c->est_per_texel_s) : 4 * EST_MIN_TEXELS;
  if (n_sub < EST_MIN_TEXELS) n_sub = EST_MIN_TEXELS;
  if (n_sub > n_tx) n_sub = n_tx;
  float *Y = NULL;
  uint8_t *mk = NULL;
  btf_logmux_rows_t rows = {0};
  btf_error_t err = {0};
  btf_logmux_heldout_t ho = {0};
  int rc = subset_rows(c, n_sub, &Y, &mk, &rows, &err);
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  if (!rc)
    rc = btf_logmux_heldout(&s->logb, s->geom, &rows, nc, Y, mk, n_sub, fo.lambda, 5, &ho, &err);
  btf_sched_logmux_rows_free(&rows);
  free(Y), free(mk);
  const double dt = btf_now_s() - now;
  c->t_est_end = btf_now_s(), c->est_cost_s = dt, c->est_per_texel_s = dt / n_sub;
  c->est_at = n_steps;
  if (rc) {
    BTF_WARN("scan", "%s: live estimate after %ld steps: %s", s->spec.id, n_steps, err.msg);
    return;
  }
  const btf_logest_t *cal = est_for(s, n_steps);
  const btf_logest_t m = btf_logest_at(cal, (int)n_steps);
  const double e = btf_logest_apply(&m, ho.frame_log_rmse);
  const double full = btf_logest_final(cal, (int)n_steps, ho.frame_log_rmse);
  BTF_INFO("scan", "%s: live estimate after %ld steps: log-RMSE %.3g, %.3g predicted for the "
           "whole schedule (held-out residual %.4g, %d texels, %.2f s)", s->spec.id, n_steps, e,
           full, ho.frame_log_rmse, n_sub, dt);
  pthread_mutex_lock(&s->mu);
  s->st.est_log_rmse = e;
  s->st.est_full_log_rmse = full;
  s->st.est_steps = (int)n_steps;
  pthread_mutex_unlock(&s->mu);
  /* early stop on the calibrated estimate: only once it stands on d rows
   * (above), like the running estimate's rule; the absolute target, or the
   * gain the rest of the schedule is predicted to bring (the same rules as
   * btf eval's unknown.md measures on prefixes) */
  char reason[128] = "";
  const btfd_scan_spec_t *sp = &s->spec;
  pthread_mutex_lock(&s->mu);
  const int n_total = s->sched.n_steps; /* a class switch changes it (executor.c) */
  pthread_mutex_unlock(&s->mu);
  if (sp->early_stop && sp->target_log_rmse > 0 && e <= sp->target_log_rmse)
    snprintf(reason, sizeof reason,
             "estimated log-RMSE reached the target (%.4g <= %.4g after %ld steps)", e,
             sp->target_log_rmse, n_steps);
  else if (sp->early_stop && sp->stop_gain > 0 && n_steps < n_total &&
           btf_logest_gain_reached(e, full, sp->stop_gain))
    snprintf(reason, sizeof reason,
             "the rest would gain < %.0f%% (estimated log-RMSE %.3g, %.3g for all %d steps, "
             "after %ld)", 100 * sp->stop_gain, e, full, n_total, n_steps);
  if (reason[0]) {
    pthread_mutex_lock(&s->mu);
    if (!s->early_stop_hit) {
      s->early_stop_hit = 1;
      snprintf(s->early_reason, sizeof s->early_reason, "%s", reason);
    }
    pthread_cond_broadcast(&s->cv);
    pthread_mutex_unlock(&s->mu);
  }
  json_t *o = json_pack("{s:I,s:i,s:b}", "steps", (json_int_t)n_steps, "texels", n_sub, "final", 0);
  if (o) {
    json_object_set_new(o, "estimated_log_rmse", isfinite(e) ? json_real(e) : json_null());
    json_object_set_new(o, "predicted_full_log_rmse", isfinite(full) ? json_real(full) : json_null());
    json_object_set_new(o, "heldout_frame_log_residual",
                        isfinite(ho.frame_log_rmse) ? json_real(ho.frame_log_rmse) : json_null());
    char *txt = json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(6));
    if (txt) btfd_scan__emit(s, "estimate", txt);
    free(txt);
  }
  json_decref(o);
}

/* A dead camera (or a lens cap) delivers images that merge to nothing but
 * noise: every entry flagged BTF_HDR_DARK. Fitted as measurements of 0 they
 * spoil the whole result (one dead view of 132 took a projection
 * from log-RMSE 0.059 to 4.16). btf_frame_dead_cameras is the rule (core.h;
 * btf reconstruct applies it too). Its rows leave the final fit (and the
 * held-out check) and are counted, and the result says which camera; the
 * preview keeps them, as it keeps every frame. The rule reads only the
 * frame, so a replayed frame is judged as the live one was. */
static void dead_images(solver_ctx_t *c, const btfd_item_t *it)
{
  btfd_scan_t *s = c->s;
  const int nc = s->n_cam, n = s->n_tx;
  if (nc < 2 || !c->dead_steps || nc > 64) return;
  unsigned char dead[64];
  float frac[64], med[64];
  if (!btf_frame_dead_cameras(&it->fr, dead, frac, med)) return;
  for (int cam = 0; cam < nc; cam++) {
    if (!dead[cam]) continue;
    memset(c->KM + (size_t)(c->n_keep + cam) * n, 0, (size_t)n);
    if (!c->dead_steps[cam]++)
      BTF_WARN("scan", "%s: step %d: camera %d read dark (%.0f%% of its entries, the others' "
               "median %.1f%%): a dead camera or a lens cap? Its images leave the final fit",
               s->spec.id, it->fr.step, cam, 100 * frac[cam], 100 * med[cam]);
    pthread_mutex_lock(&s->mu);
    s->st.dead_images++;
    pthread_mutex_unlock(&s->mu);
  }
}

static void decide_class(solver_ctx_t *c); /* with the final fit's class choice, below */
static void decide_fallback(solver_ctx_t *c); /* the fallback extension, below */

static void process_frame(solver_ctx_t *c, btfd_item_t *it)
{
  btfd_scan_t *s = c->s;
  btf_error_t err = {0};
  const int d = s->d, n = s->n_tx, nc = s->n_cam;
  const double t0 = btf_now_s();
  double tprev = 0, tsolve = 0;
  int n_png = 0;
  const btf_schedule_t view = sched_view(s);
  int rc = btf_sched_rows(&view, s->geom, s->basis.U, d, it->fr.step, c->a, &err);
  if (rc) {
    fail(c, &err, "operator rows");
    return;
  }
  /* Only saturated entries are masked: their radiance is a lower bound.
   * A BTF_HDR_DARK entry is the merge's unbiased estimate of a radiance
   * indistinguishable from 0 (it may be <= 0): it tells the fit that the
   * texel is dark under this pattern, which is information, and masking it
   * would also cost a per-column system in every solve (online.c). */
  for (size_t k = 0; k < (size_t)nc * n; k++)
    c->mask[k] = !(it->fr.flags[k] & BTF_HDR_SATURATED);
  double e = NAN;
  const int k = it->fr.step;
  const int recorded = c->rec_err && k >= 0 && k < c->rec_n && isfinite(c->rec_err[k]) &&
                       c->rec_sum[k] == it->fr.checksum;
  if (c->n_added > 0 && recorded) {
    e = c->rec_err[k]; /* as the live frame predicted it (a replay's previews are not its) */
  } else if (c->n_added > 0) {
    if ((rc = btf_online_predict(c->on, c->a, nc, it->fr.radiance, c->mask, &e, &err))) {
      fail(c, &err, "predict");
      return;
    }
    if (c->err_log && isfinite(e)) {
      fprintf(c->err_log, "%d\t%016llx\t%.17g\n", k, (unsigned long long)it->fr.checksum, e);
      fflush(c->err_log);
    }
  }
  if (c->n_added > 0) {
    if (c->n_err == c->cap_err) {
      int nc2 = c->cap_err ? 2 * c->cap_err : 64;
      double *q = realloc(c->errs, sizeof(double) * nc2);
      if (!q) {
        btf_error_set(&err, BTF_ENOMEM, "out of memory");
        fail(c, &err, "running estimate");
        return;
      }
      c->errs = q, c->cap_err = nc2;
    }
    /* a frame with every entry masked predicts nothing (NaN): not counted */
    if (isfinite(e))
      c->errs[c->n_err++] = e;
  }
  if (c->n_keep + nc > c->cap_keep) {
    long cap = c->cap_keep ? 2 * c->cap_keep : (long)s->n_cap * nc;
    while (cap < c->n_keep + nc)
      cap *= 2;
    float *ka = realloc(c->KA, sizeof(float) * (size_t)cap * d);
    if (ka)
      c->KA = ka;
    float *ky = ka ? realloc(c->KY, sizeof(float) * (size_t)cap * n) : NULL;
    if (ky)
      c->KY = ky;
    uint8_t *km = ky ? realloc(c->KM, (size_t)cap * n) : NULL;
    if (km)
      c->KM = km;
    int *st = km ? realloc(c->steps, sizeof(int) * (size_t)(cap / nc + 1)) : NULL;
    if (st)
      c->steps = st;
    float *kn = st ? realloc(c->KN, sizeof(float) * (size_t)cap) : NULL;
    if (kn)
      c->KN = kn;
    if (!kn) {
      btf_error_set(&err, BTF_ENOMEM, "out of memory keeping %ld rows of %d texels", cap, n);
      fail(c, &err, "keep frame");
      return;
    }
    c->cap_keep = cap;
  }
  memcpy(c->KA + (size_t)c->n_keep * d, c->a, sizeof(float) * (size_t)nc * d);
  memcpy(c->KY + (size_t)c->n_keep * n, it->fr.radiance, sizeof(float) * (size_t)nc * n);
  for (size_t k = 0; k < (size_t)nc * n; k++)
    c->KM[(size_t)c->n_keep * n + k] = !(it->fr.flags[k] & BTF_HDR_SATURATED);
  dead_images(c, it);
  for (int cam = 0; cam < nc; cam++) c->KN[c->n_keep + cam] = it->fr.noise_sd[cam];
  c->steps[c->n_keep / nc] = it->fr.step;
  c->n_keep += nc;
  if ((rc = btf_online_add_frame(c->on, c->a, nc, it->fr.radiance, c->mask, &err))) {
    fail(c, &err, "add frame");
    return;
  }
  c->n_added++;
  if (isfinite(it->noise_rel))
    c->noise_sum += it->noise_rel, c->noise_n++;
  if (c->n_added % c->preview_every == 0)
    c->preview_due = 1;
  int backlog;
  pthread_mutex_lock(&s->mu);
  backlog = s->q_cap >= 2 && 2 * s->q_len >= s->q_cap;
  pthread_mutex_unlock(&s->mu);
  if (c->preview_due && backlog)
    c->previews_deferred++;
  if (c->preview_due && !backlog) {
    c->preview_due = 0;
    double tp = btf_now_s();
    if ((rc = btf_online_preview(c->on, c->Vp, &err))) {
      fail(c, &err, "preview");
      return;
    }
    /* the picture is for people: at most one write (two fsyncs) a second,
     * and one at the end; the preview solve itself is never skipped */
    tsolve = btf_now_s() - tp;
    if (tp - c->t_png >= PNG_PERIOD_S) {
      c->t_png = tp;
      n_png = 1;
      if ((rc = write_preview(c, 0, &err)))
        /* a preview picture that cannot be written is not worth the scan */
        BTF_WARN("scan", "%s: preview.png: %s", s->spec.id, err.msg);
    }
    tprev = btf_now_s() - tp;
  }
  early_stop_check(c);
  decide_class(c);
  decide_fallback(c);
  live_estimate(c);
  const double dt = btf_now_s() - t0;
  pthread_mutex_lock(&s->mu);
  if (isfinite(e))
    s->st.running_err = e;
  s->tm.solver_s += dt;
  s->tm.preview_s += tprev;
  s->tm.previews += tprev > 0;
  s->tm.preview_solve_s += tsolve;
  s->tm.pngs += n_png;
  s->tm.solver_frames++;
  s->tm.previews_deferred = c->previews_deferred;
  pthread_mutex_unlock(&s->mu);
}

static json_t *jnum(double v)
{
  return isfinite(v) ? json_real(v) : json_null();
}

/* The relative Eq. 6 solve (btf_recon_opts_product) of the kept frames. */
static int solve_relative(solver_ctx_t *c, json_t *m, btf_factor_t *f, btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  int rc = btf_factor_alloc(f, s->geom, s->d, 1);
  if (rc)
    return btf_error_set(err, rc, "result: out of memory");
  btf_recon_info_t info;
  btf_recon_opts_t ro = c->ro;
  ro.mask_nonfinite = 1;
  ro.row_noise = c->KN; /* the camera's floor of each kept row */
  if (!(ro.lambda >= 0))
    ro.lambda = 0.01;
  memset(&info, 0, sizeof info);
  rc = btf_recon_solve(c->KA, (int)c->n_keep, s->d, c->KY, s->n_tx, c->KM, s->basis.sigma, &ro,
                       f->V, &info, err);
  if (rc)
    return rc;
  size_t nv = (size_t)s->d * s->n_tx;
  for (size_t k = 0; k < nv; k++)
    if (!isfinite(f->V[k]))
      return btf_error_set(err, BTF_ENUMERIC, "final solve gave a non-finite coefficient (%zu)",
                           k);
  memcpy(f->U, s->basis.U, sizeof(float) * (size_t)s->n_lv * s->d);
  memcpy(f->sigma, s->basis.sigma, sizeof(float) * s->d);
  json_object_set_new(m, "fit", json_string("relative"));
  json_object_set_new(m, "lambda", jnum(info.lambda));
  json_object_set_new(m, "kappa", jnum(info.kappa));
  json_object_set_new(m, "weighting", json_string(c->ro.weighting == BTF_RECON_RELATIVE
                                                      ? "relative"
                                                      : "plain"));
  f->meta_json = json_dumps(m, JSON_COMPACT);
  return f->meta_json ? 0 : btf_error_set(err, BTF_ENOMEM, "result: out of memory");
}

/* path as the result names it: relative to the state directory (the scan
 * directory's grandparent), so a result handed on carries no server path;
 * a path outside it by its file name. */
static const char *state_rel(const btfd_scan_spec_t *sp, const char *path)
{
  const char *cut = strstr(sp->scan_dir, "/scans/");
  const size_t n = cut ? (size_t)(cut - sp->scan_dir) : 0;
  if (n && !strncmp(path, sp->scan_dir, n) && path[n] == '/') return path + n + 1;
  const char *b = strrchr(path, '/');
  return b ? b + 1 : path;
}

/* "class": "auto": every class's held-out frame residual on these rows and
 * readings (Y, mask: n_tx columns), btfd's held-out check: class 0 the
 * scan's own (s->logb, spec.cls), class k spec.alt_cls[k - 1]. r[k] is NaN
 * where the check cannot run (ok[k] 0, the first such message in why);
 * each residual goes into res by the class's name. Returns the class with
 * the lowest finite residual, -1 when none has one. */
static int class_residuals(btfd_scan_t *s, const btf_logmux_rows_t *rows, const float *Y,
                           const uint8_t *mask, int n_tx, double *r, int *ok,
                           btf_logmux_heldout_t *hos, json_t *res, char *why, size_t why_n)
{
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  int best = -1;
  for (int k = 0; k < 1 + s->spec.n_alt; k++) {
    const btf_logbasis_t *lb = k ? &s->alt_logb[k - 1] : &s->logb;
    btf_error_t e = {0};
    const int rk = btf_logmux_heldout(lb, s->geom, rows, s->n_cam, Y, mask, n_tx, fo.lambda, 5,
                                      &hos[k], &e);
    ok[k] = !rk;
    r[k] = rk ? NAN : hos[k].frame_log_rmse;
    if (rk && why && !why[0]) snprintf(why, why_n, "%s", e.msg);
    if (isfinite(r[k]) && (best < 0 || r[k] < r[best])) best = k;
    json_object_set_new(res, k ? s->spec.alt_cls[k - 1] : s->spec.cls,
                        isfinite(r[k]) ? json_real(r[k]) : json_null());
  }
  return best;
}

/* "class": "auto": the class whose log basis predicts the held-out frames
 * best (btf_logmux_heldout, the final fit's own check; btf eval --classes
 * measures the rule) becomes the scan's, before the final fit. Its log
 * basis and calibration replace the probe's; the choice and every class's
 * residual go into the result's meta (m), an event and the status. */
static int choose_class(solver_ctx_t *c, const btf_logmux_rows_t *rows, const uint8_t *mask,
                        json_t *m, btf_logmux_heldout_t *chosen_ho, int *have_ho,
                        btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  double r[1 + BTFD_ALT_MAX];
  btf_logmux_heldout_t hos[1 + BTFD_ALT_MAX];
  int ok[1 + BTFD_ALT_MAX];
  json_t *res = json_object();
  char why[sizeof err->msg] = "";
  /* a class whose check cannot run is out of the choice, said below */
  int best = class_residuals(s, rows, c->KY, mask, s->n_tx, r, ok, hos, res, why, sizeof why);
  /* probe: the class whose schedule the scan started on; so_far: the
   * scan's class before this choice (the first frames' where they chose) */
  char probe[32], so_far[32], chosen[32];
  snprintf(probe, sizeof probe, "%s", s->cls_probe[0] ? s->cls_probe : s->spec.cls);
  snprintf(so_far, sizeof so_far, "%s", s->spec.cls);
  /* no residual at all (too few frames for the check): the probe's class
   * stays, and the choice says it was not made */
  const int none = best < 0;
  if (none) {
    best = 0;
    BTF_WARN("scan", "%s: class auto: no class could be checked (%s): %s is kept",
             s->spec.id, why[0] ? why : "no finite held-out residual", so_far);
  }
  snprintf(chosen, sizeof chosen, "%s", best ? s->spec.alt_cls[best - 1] : so_far);
  /* the final fit's own held-out check is this one: the same basis, rows,
   * readings and lambda */
  *have_ho = ok[best];
  if (ok[best]) *chosen_ho = hos[best];
  json_t *ch = json_pack("{s:s,s:s,s:s,s:s,s:o,s:b}", "rule", "lowest held-out frame residual",
                         "probe", probe, "before", so_far, "chosen", chosen, "residuals", res,
                         "made", !none);
  /* the chosen class's basis and calibration are the scan's from here */
  if (best) btfd_scan__swap_class(s, best - 1, 0);
  /* the choice on the first frames, and the switch it made */
  pthread_mutex_lock(&s->mu);
  json_t *early = s->early_json ? json_loads(s->early_json, 0, NULL) : NULL;
  const int sw_at = s->st.switch_at, sw_add = s->st.switch_added, sw_drop = s->st.switch_dropped;
  pthread_mutex_unlock(&s->mu);
  if (ch && early) {
    json_object_set_new(early, "switch",
                        sw_at ? json_pack("{s:i,s:i,s:i}", "at_step", sw_at, "steps_added",
                                          sw_add, "steps_dropped", sw_drop)
                              : json_null());
    json_object_set_new(ch, "first_frames", early);
  } else {
    json_decref(early);
  }
  json_object_set_new(m, "class", json_string(chosen));
  if (ch) {
    char *txt = json_dumps(ch, JSON_COMPACT | JSON_REAL_PRECISION(6));
    if (txt) btfd_scan__emit(s, "class", txt);
    free(txt);
    json_object_set_new(m, "class_choice", ch);
  }
  pthread_mutex_lock(&s->mu);
  snprintf(s->st.cls_chosen, sizeof s->st.cls_chosen, "%s", chosen);
  pthread_mutex_unlock(&s->mu);
  BTF_INFO("scan", "%s: class auto on all %d steps: %s (held-out residual %.4f; %s, the "
           "class so far, %.4f)", s->spec.id, rows->m / s->n_cam, chosen, r[best], so_far,
           r[0]);
  return 0;
}

/* "class": "auto" on the first frames (spec.probe_steps, scan.h): the
 * final fit's rule (the lowest held-out frame residual) on the frames of
 * the first probe_steps steps, over a strided subset of at most
 * DECIDE_TEXELS texels (a statistic, as the live estimate's is; every
 * texel would cost a final fit per class at paper size). A class other
 * than the probe becomes the scan's here (its basis for the live
 * estimate, its calibration), and its schedule, where it has one, goes to
 * the executor, which waits at step probe_steps for this choice. The
 * final fit chooses again on every frame. Replayed frames decide as the
 * live ones did, unless the choice is on record (amend.json). */
#define DECIDE_TEXELS 1024
static void decide_class(solver_ctx_t *c)
{
  btfd_scan_t *s = c->s;
  const btfd_scan_spec_t *sp = &s->spec;
  if (s->cls_decided || sp->probe_steps <= 0 || sp->n_alt <= 0 || c->n_added < sp->probe_steps)
    return;
  const int nc = s->n_cam, n_tx = s->n_tx;
  const long n_steps = c->n_keep / nc;
  const int n_sub = n_tx < DECIDE_TEXELS ? n_tx : DECIDE_TEXELS;
  float *Y = NULL;
  uint8_t *mk = NULL;
  btf_logmux_rows_t rows = {0};
  btf_error_t err = {0};
  int rc = subset_rows(c, n_sub, &Y, &mk, &rows, &err);
  double r[1 + BTFD_ALT_MAX];
  int ok[1 + BTFD_ALT_MAX];
  btf_logmux_heldout_t hos[1 + BTFD_ALT_MAX];
  json_t *res = json_object();
  const int best =
      rc ? -1 : class_residuals(s, &rows, Y, mk, n_sub, r, ok, hos, res, NULL, 0);
  btf_sched_logmux_rows_free(&rows);
  free(Y), free(mk);
  if (rc)
    BTF_WARN("scan", "%s: class auto on the first %ld steps: %s: the probe is kept", sp->id,
             n_steps, err.msg);
  char probe[32], chosen[32], path[1024] = "";
  snprintf(probe, sizeof probe, "%s", sp->cls);
  const int made = best >= 0;
  if (best > 0) {
    snprintf(path, sizeof path, "%s", sp->alt_schedule[best - 1]);
    btfd_scan__swap_class(s, best - 1, path[0] != 0);
  }
  snprintf(chosen, sizeof chosen, "%s", s->spec.cls);
  json_t *o = json_pack("{s:s,s:s,s:I,s:o,s:b,s:b}", "probe", probe, "chosen", chosen, "steps",
                        (json_int_t)n_steps, "residuals", res, "made", made, "switch",
                        path[0] != 0);
  char *txt = o ? json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(6)) : NULL;
  json_decref(o);
  BTF_INFO("scan", "%s: class auto on the first %ld steps: %s (held-out residual %.4f; the "
           "probe %s's %.4f)%s", sp->id, n_steps, chosen, made ? r[best] : NAN, probe,
           made ? r[0] : NAN, path[0] ? ": its schedule takes over" : "");
  if (txt) btfd_scan__emit(s, "class", txt);
  pthread_mutex_lock(&s->mu);
  s->cls_decided = 1;
  snprintf(s->switch_path, sizeof s->switch_path, "%s", path);
  snprintf(s->cls_probe, sizeof s->cls_probe, "%s", probe);
  snprintf(s->st.cls_early, sizeof s->st.cls_early, "%s", chosen);
  free(s->early_json);
  s->early_json = txt;
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
}

/* The fallback extension's check (fallback.c): once the default
 * schedule's fb_from steps are in, the final fit's held-out rule on their
 * frames (over at most DECIDE_TEXELS texels, as the class choice), with
 * the calibration of that many steps: where it reads "sample outside the
 * basis" (solver.h btf_logfit_outside) the executor, waiting at step
 * fb_from, goes on with the fallback's steps, and the estimate takes the
 * extended schedule's calibration. A check that cannot run keeps the
 * default (logged). */
static void decide_fallback(solver_ctx_t *c)
{
  btfd_scan_t *s = c->s;
  const int nc = s->n_cam, n_tx = s->n_tx;
  if (!s->fb_from || s->fb_decided || c->n_added < s->fb_from || !s->logb.d) return;
  const long n_steps = c->n_keep / nc;
  const int n_sub = n_tx < DECIDE_TEXELS ? n_tx : DECIDE_TEXELS;
  float *Y = NULL;
  uint8_t *mk = NULL;
  btf_logmux_rows_t rows = {0};
  btf_error_t err = {0};
  btf_logmux_heldout_t ho = {0};
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  int rc = subset_rows(c, n_sub, &Y, &mk, &rows, &err);
  if (!rc)
    rc = btf_logmux_heldout(&s->logb, s->geom, &rows, nc, Y, mk, n_sub, fo.lambda, 5, &ho, &err);
  btf_sched_logmux_rows_free(&rows);
  free(Y), free(mk);
  const btf_logest_t at = btf_logest_at(&s->spec.est, (int)n_steps);
  const btf_logest_t *est = at.e0 > 0 ? &at : NULL;
  const int extend = !rc && btf_logfit_outside(&ho, est);
  const double e = btf_logest_apply(est, ho.frame_log_rmse);
  if (rc)
    BTF_WARN("scan", "%s: fallback check after %ld steps: %s: the default schedule only",
             s->spec.id, n_steps, err.msg);
  json_t *o = json_pack("{s:s,s:I,s:b,s:o,s:o,s:o,s:o,s:f}", "rule",
                        "sample outside the basis on the default schedule's frames", "steps",
                        (json_int_t)n_steps, "extend", extend, "heldout_frame_log_residual",
                        isfinite(ho.frame_log_rmse) ? json_real(ho.frame_log_rmse) : json_null(),
                        "estimated_log_rmse", isfinite(e) ? json_real(e) : json_null(),
                        "reference_log_rmse", est ? json_real(est->e0) : json_null(),
                        "steps_added", json_integer(extend ? s->fb_n : 0), "budget_s",
                        s->spec.fallback_budget_s);
  char *txt = o ? json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(6)) : NULL;
  json_decref(o);
  BTF_INFO("scan", "%s: fallback check after %ld steps: held-out residual %.4g, estimated "
           "log-RMSE %.3g: %s", s->spec.id, n_steps, ho.frame_log_rmse, e,
           extend ? "sample outside the basis, the fallback's steps follow"
                  : "the default schedule is enough");
  if (txt) btfd_scan__emit(s, "fallback", txt);
  pthread_mutex_lock(&s->mu);
  s->fb_decided = 1;
  s->fb_extend = extend; /* est_for: the union's calibration once its steps are in */
  free(s->fb_json);
  s->fb_json = txt;
  pthread_cond_broadcast(&s->cv);
  pthread_mutex_unlock(&s->mu);
}

/* The log fit (solver/logresult.c, what `btf reconstruct --log-basis`
 * writes) of the kept frames, rows in the order they arrived. The mask is
 * the saturation mask and, as offline, no non-finite value. */
static int solve_log(solver_ctx_t *c, json_t *m, btf_factor_t *f, json_t *quality,
                     btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  const size_t ne = (size_t)c->n_keep * s->n_tx;
  btf_logmux_rows_t rows = {0};
  uint8_t *mask = malloc(ne ? ne : 1);
  char *extra = NULL;
  int rc = 0;
  if (!mask)
    return btf_error_set(err, BTF_ENOMEM, "log fit: out of memory");
  for (size_t e = 0; e < ne; e++)
    mask[e] = c->KM[e] && isfinite(c->KY[e]);
  rc = sched_rows(s, s->geom, c->steps, (int)(c->n_keep / s->n_cam), &rows,
                             err);
  rows.noise = c->KN; /* the camera's floor for each kept row */
  btf_logmux_heldout_t ho;
  int have_ho = 0;
  if (!rc && s->spec.n_alt > 0) rc = choose_class(c, &rows, mask, m, &ho, &have_ho, err);
  if (!rc) {
    json_object_set_new(m, "fit", json_string("log"));
    json_object_set_new(m, "log_basis", json_string(state_rel(&s->spec, s->spec.log_basis_path)));
    extra = json_dumps(m, JSON_COMPACT | JSON_REAL_PRECISION(9));
    if (!extra)
      rc = btf_error_set(err, BTF_ENOMEM, "log fit: out of memory");
  }
  if (!rc) {
    btf_logfit_opts_t fo;
    btf_logfit_opts_default(&fo);
    fo.gamma = s->spec.log_gamma;
    fo.rank = s->spec.log_rank;
    btf_logmux_info_t info;
    rc = btf_logmux_result(&s->logb, s->geom, &rows, c->KY, mask, &fo, extra, f, &info, err);
    if (!rc && info.n_unconverged)
      BTF_INFO("scan", "%s: log fit: %ld of %d texels stopped at the iteration cap", s->spec.id,
               info.n_unconverged, s->n_tx);
    /* the fit's own quality flags, and its held-out check: every 5th
     * step's frames predicted by a fit of the others */
    if (!rc && !have_ho)
      rc = btf_logmux_heldout(&s->logb, s->geom, &rows, s->n_cam, c->KY, mask, s->n_tx,
                              fo.lambda, 5, &ho, err);
    if (!rc) {
      json_t *q = json_object_get(quality, "warnings");
      /* the model of this many steps: an early-stopped scan is anchored
       * at the reference's error on the same prefix */
      const btf_logest_t *cal = est_for(s, (long)(c->n_keep / s->n_cam));
      const btf_logest_t at = btf_logest_at(cal, (int)(c->n_keep / s->n_cam));
      const btf_logest_t *est = at.e0 > 0 ? &at : NULL;
      const double e = btf_logest_apply(est, ho.frame_log_rmse);
      const size_t n_before = json_array_size(q);
      btf_logfit_flags(&info, &ho, est, NAN, 0, s->n_lv, s->n_tx, q);
      /* class auto: outside the chosen class's basis is outside every
       * class's, since the chosen one predicts the held-out frames best;
       * the headline says so: the sample fits no class */
      const char *w0 = json_string_value(json_array_get(q, n_before));
      if (s->spec.n_alt > 0 && w0 && !strncmp(w0, "sample outside the basis", 24)) {
        char w[300];
        snprintf(w, sizeof w, "the sample fits none of the %d classes well (the best is %s): %s",
                 1 + s->spec.n_alt, s->spec.cls, w0);
        json_array_set_new(q, n_before, json_string(w));
      }
      json_object_set_new(quality, "estimated_log_rmse", jnum(e));
      /* an early-stopped scan: what the rest would have brought, as the
       * stop rule saw it (stop_gain) */
      const int n_done = (int)(c->n_keep / s->n_cam);
      const double full = est ? btf_logest_final(cal, n_done, ho.frame_log_rmse) : NAN;
      json_object_set_new(quality, "predicted_full_log_rmse", jnum(full));
      if (est)
        json_object_set_new(quality, "estimate",
                            json_pack("{s:f,s:f,s:f,s:f,s:i}", "reference_log_rmse", est->e0,
                                      "reference_residual", est->r0, "c", est->c, "b", est->b,
                                      "calibration_samples", est->n_cal));
      json_object_set_new(quality, "heldout_reference", jnum(est ? est->r0 : NAN));
      pthread_mutex_lock(&s->mu);
      s->st.est_log_rmse = e;
      s->st.est_full_log_rmse = full;
      s->st.est_steps = n_done;
      s->st.est_final = 1;
      pthread_mutex_unlock(&s->mu);
      json_object_set_new(quality, "clamped", json_integer(info.n_clamped));
      json_object_set_new(quality, "unconverged_texels", json_integer(info.n_unconverged));
      /* the weight model's rejections (docs/data.md): a few are the basis's
       * own misses; more than 1% of the readings is flawed data */
      json_object_set_new(quality, "rejected_readings", json_integer(info.n_rejected));
      const double readings = (double)c->n_keep * s->n_tx;
      if (readings > 0 && info.n_rejected > 0.01 * readings) {
        char w[200];
        snprintf(w, sizeof w, "%.1f%% of the readings were rejected as flawed (hot, negative or "
                 "off-scale pixels) and left out of the fit", 100 * info.n_rejected / readings);
        json_array_append_new(q, json_string(w));
      }
      json_object_set_new(quality, "level", json_real(info.level));
      json_object_set_new(quality, "heldout_frame_log_residual", jnum(ho.frame_log_rmse));
      json_object_set_new(quality, "heldout_steps", json_integer(ho.steps_held));
      /* the fallback extension's decision (fallback.c), as the event told it */
      pthread_mutex_lock(&s->mu);
      json_t *fb = s->fb_json ? json_loads(s->fb_json, 0, NULL) : NULL;
      pthread_mutex_unlock(&s->mu);
      if (fb) json_object_set_new(quality, "fallback", fb);
    }
  }
  free(extra);
  free(mask);
  btf_sched_logmux_rows_free(&rows);
  return rc;
}

/* The result's picture for preview.png, by the result's own expansion. */
static int result_preview(solver_ctx_t *c, const btf_factor_t *f, btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  if (!s->logb.d) {
    /* the running preview is plain Eq. 6 (cheap enough for every frame),
     * far noisier in the dark rows */
    memcpy(c->Vp, f->V, sizeof(float) * (size_t)s->d * s->n_tx);
    return write_preview(c, 1, err);
  }
  btf_logresult_t lr;
  int rc = btf_logresult_from_factor(f, &lr, err);
  if (rc != 1)
    return rc < 0 ? rc : btf_error_set(err, BTF_EFORMAT, "preview: not a log-model result");
  int lv[BTFD_PREVIEW_MAX];
  char label[BTFD_PREVIEW_MAX][48];
  const int nc = preview_cells(s, lv, label);
  float *img[BTFD_PREVIEW_MAX] = {0};
  rc = 0;
  for (int q = 0; q < nc && !rc; q++)
    rc = (img[q] = malloc(sizeof(float) * s->n_tx))
             ? btf_logresult_rows(f, &lr, lv[q], 1, img[q], err)
             : btf_error_set(err, BTF_ENOMEM, "preview: out of memory");
  if (!rc) rc = write_png(c, nc, img, label, 1, err);
  for (int q = 0; q < nc; q++) free(img[q]);
  btf_logresult_free(&lr);
  return rc;
}

/* Adds the quality object to the result's meta, with its verdict ("ok",
 * or "warning" and the first warning), and shows it in the status (the
 * message of a completed scan), the log and a "quality" event. */
static int attach_quality(btfd_scan_t *s, btf_factor_t *f, json_t *quality, btf_error_t *err)
{
  json_t *w = json_object_get(quality, "warnings");
  const size_t nw = json_array_size(w);
  json_object_set_new(quality, "verdict", json_string(nw ? "warning" : "ok"));
  json_t *meta = f->meta_json ? json_loads(f->meta_json, 0, NULL) : json_object();
  if (!meta)
    return btf_error_set(err, BTF_EFORMAT, "result: its meta is not JSON");
  json_object_set(meta, "quality", quality);
  char *txt = json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9));
  json_decref(meta);
  if (!txt)
    return btf_error_set(err, BTF_ENOMEM, "result: out of memory");
  free(f->meta_json);
  f->meta_json = txt;
  for (size_t i = 0; i < nw; i++)
    BTF_WARN("scan", "%s: quality: %s", s->spec.id, json_string_value(json_array_get(w, i)));
  pthread_mutex_lock(&s->mu);
  snprintf(s->st.verdict, sizeof s->st.verdict, "%s", nw ? "warning" : "ok");
  if (nw)
    snprintf(s->st.warning, sizeof s->st.warning, "%s%s",
             json_string_value(json_array_get(w, 0)), nw > 1 ? " (and more: see the result)" : "");
  pthread_mutex_unlock(&s->mu);
  char *ev = json_dumps(quality, JSON_COMPACT | JSON_REAL_PRECISION(6));
  if (ev)
    btfd_scan__emit(s, "quality", ev);
  free(ev);
  return 0;
}

/* Final solve and result.exr (tmp + fsync + rename, core btf_factor_write). */
static int finish(solver_ctx_t *c, btf_error_t *err)
{
  btfd_scan_t *s = c->s;
  const double t0 = btf_now_s();
  if (c->n_added == 0)
    return btf_error_set(err, BTF_ESTATE, "no frame was captured: no result");
  double final_err = c->n_err >= ES_WINDOW ? smoothed(c, c->n_err - 1)
                                           : (c->n_err ? c->errs[c->n_err - 1] : NAN);
  pthread_mutex_lock(&s->mu);
  s->st.final_err = final_err;
  json_t *m = json_pack("{s:s, s:s, s:I, s:I, s:s, s:s}", "scan", s->spec.id, "sample",
                        s->spec.sample, "steps_used", (json_int_t)c->n_added, "steps_total",
                        (json_int_t)s->sched.n_steps, "stop_reason", s->st.stop_reason,
                        "backends", s->st.backends);
  pthread_mutex_unlock(&s->mu);
  if (!m)
    return btf_error_set(err, BTF_ENOMEM, "result: out of memory");
  json_object_set_new(m, "final_err", jnum(final_err));
  if (s->spec.cls[0]) json_object_set_new(m, "class", json_string(s->spec.cls));
  btf_factor_t f;
  memset(&f, 0, sizeof f);
  /* quality flags: the capture's (saturation, retakes), the fit's
   * (btf_logfit_flags), and a verdict, in the result's meta and the status */
  json_t *quality = json_pack("{s:[]}", "warnings");
  if (!quality) {
    json_decref(m);
    return btf_error_set(err, BTF_ENOMEM, "result: out of memory");
  }
  pthread_mutex_lock(&s->mu);
  const long n_sat = s->st.saturated, n_ret = s->st.retakes;
  pthread_mutex_unlock(&s->mu);
  const double n_entries = (double)c->n_added * s->n_cam * s->n_tx;
  json_object_set_new(quality, "saturated", json_integer(n_sat));
  json_object_set_new(quality, "retakes", json_integer(n_ret));
  /* a dead camera first: it is the cause of whatever else reads wrong */
  long n_dead = 0;
  json_t *dead = json_array();
  for (int cam = 0; cam < s->n_cam && c->dead_steps; cam++) {
    if (!c->dead_steps[cam]) continue;
    n_dead += c->dead_steps[cam];
    json_array_append_new(dead, json_pack("{s:i,s:i}", "camera", cam, "steps",
                                          c->dead_steps[cam]));
    char w[200];
    snprintf(w, sizeof w, "camera %d read dark in %d of %ld steps while the others did not (a "
             "dead camera or a lens cap?): its images were left out of the fit", cam,
             c->dead_steps[cam], c->n_added);
    json_array_append_new(json_object_get(quality, "warnings"), json_string(w));
  }
  json_object_set_new(quality, "dead_images", json_integer(n_dead));
  json_object_set_new(quality, "dead_cameras", dead ? dead : json_null());
  btf_logfit_flags(NULL, NULL, 0, n_entries > 0 ? n_sat / n_entries : NAN, n_ret, s->n_lv,
                   s->n_tx, json_object_get(quality, "warnings"));
  int rc = s->logb.d ? solve_log(c, m, &f, quality, err) : solve_relative(c, m, &f, err);
  json_decref(m);
  if (!rc) rc = attach_quality(s, &f, quality, err);
  json_decref(quality);
  char path[1200];
  snprintf(path, sizeof path, "%s/result.exr", s->spec.scan_dir);
  if (!rc)
    rc = btf_factor_write(path, &f, err);
  if (!rc && c->Vp) {
    btf_error_t perr = {0};
    if (result_preview(c, &f, &perr))
      BTF_WARN("scan", "%s: preview.png: %s", s->spec.id, perr.msg);
  }
  btf_factor_free(&f);
  if (!rc) {
    pthread_mutex_lock(&s->mu);
    s->result_written = 1;
    s->tm.final_s = btf_now_s() - t0;
    pthread_mutex_unlock(&s->mu);
  }
  return rc;
}

/* The reconstruction options of the final solve: the product's (solver.h
 * btf_recon_opts_product). The preview is plain Eq. 6 with the same lambda. */
static void final_opts(btfd_scan_t *s, btf_recon_opts_t *o)
{
  int multiplexed = 0;
  for (int p = 0; p < s->sched.n_pat && !multiplexed; p++) {
    int on = 0;
    for (int l = 0; l < s->sched.n_led; l++)
      on += s->sched.P[(size_t)p * s->sched.n_led + l] != 0;
    multiplexed = on > 1;
  }
  btf_recon_opts_product(o, s->basis.U, s->n_lv, s->d, multiplexed);
}

/* The running error of a replayed frame must be the one its live self
 * predicted: the replay folds frames in faster than the rig took them, so
 * its previews are deferred at other moments, and a recomputed residual
 * (and final_err, and an early stop on it) would differ after a kill -9.
 * So each residual, the step and the frame's checksum are appended to
 * running_err.tsv as computed, and read back here; a line whose checksum
 * is not the replayed frame's is not used. A log that cannot be written
 * costs only that. */
static void err_log_open(solver_ctx_t *c)
{
  btfd_scan_t *s = c->s;
  const int n = s->n_cap;
  char path[1200];
  snprintf(path, sizeof path, "%s/running_err.tsv", s->spec.scan_dir);
  c->rec_n = n;
  c->rec_err = malloc(sizeof(double) * (size_t)(n > 0 ? n : 1));
  c->rec_sum = calloc((size_t)(n > 0 ? n : 1), sizeof(uint64_t));
  if (!c->rec_err || !c->rec_sum) {
    free(c->rec_err), free(c->rec_sum);
    c->rec_err = NULL, c->rec_sum = NULL;
    return;
  }
  for (int k = 0; k < n; k++) c->rec_err[k] = NAN;
  FILE *f = fopen(path, "r");
  int got = 0;
  if (f) {
    int k;
    unsigned long long sum;
    double e;
    while (fscanf(f, "%d %llx %lg", &k, &sum, &e) == 3)
      if (k >= 0 && k < n && isfinite(e)) c->rec_err[k] = e, c->rec_sum[k] = sum, got++;
    fclose(f);
  }
  c->err_log = fopen(path, "a");
  if (!c->err_log)
    BTF_WARN("scan", "%s: %s: %s (a resume recomputes the running error)", s->spec.id, path,
             strerror(errno));
  if (got) BTF_INFO("scan", "%s: %d recorded running errors for the replay", s->spec.id, got);
}

void *btfd_solver_main(void *arg)
{
  btfd_scan_t *s = arg;
  solver_ctx_t c;
  memset(&c, 0, sizeof c);
  c.s = s;
  btf_error_t err = {0};
  const int d = s->d, n = s->n_tx;
  final_opts(s, &c.ro);
  btf_online_opts_t oo;
  btf_online_opts_default(&oo);
  oo.recon = c.ro;
  oo.keep_frames = 0; /* the final solve keeps its own frames (full mask) */
  /* score about 4096 columns per prediction: it is a statistic, and the full
   * product would cost as much as folding the frame in at `paper` */
  oo.predict_stride = n > 4096 ? n / 4096 : 1;
  const double lambda = c.ro.lambda >= 0 ? c.ro.lambda : 0.01;
  c.preview_every = (double)d * d * n <= (double)(1 << 30) ? 1 : 8;
  c.a = malloc(sizeof(float) * (size_t)s->n_cam * d);
  c.mask = malloc((size_t)s->n_cam * n);
  c.Vp = calloc((size_t)d * n, sizeof(float));
  c.dead_steps = calloc((size_t)s->n_cam, sizeof(int));
  if (!c.a || !c.mask || !c.Vp || !c.dead_steps) {
    btf_error_set(&err, BTF_ENOMEM, "out of memory (%d x %d)", d, n);
    fail(&c, &err, "start");
  } else if (btf_online_create(d, n, s->basis.sigma, lambda, &oo, &c.on, &err)) {
    fail(&c, &err, "start");
  }
  err_log_open(&c);
  for (;;) {
    btfd_item_t *it = pop(s);
    if (it->end) {
      int solve = it->solve;
      btfd_item_free(it);
      if (solve && !c.failed) {
        /* preview.png shows the final frames */
        if (!c.preview_due || !btf_online_preview(c.on, c.Vp, &err))
          write_preview(&c, 0, &err);
        if (finish(&c, &err))
          fail(&c, &err, "final solve");
      }
      break;
    }
    if (!c.failed) {
      if (btfd_scan__test_solver_delay_s > 0) {
        double t = btfd_scan__test_solver_delay_s;
        struct timespec ts = {(time_t)t, (long)((t - (time_t)t) * 1e9)};
        nanosleep(&ts, NULL);
      }
      process_frame(&c, it);
    }
    btfd_item_free(it);
  }
  btf_online_free(c.on);
  if (c.err_log) fclose(c.err_log);
  free(c.rec_err), free(c.rec_sum);
  free(c.a), free(c.mask), free(c.Vp), free(c.errs), free(c.KA), free(c.KY), free(c.KM), free(c.KN),
      free(c.steps);
  free(c.dead_steps);
  return NULL;
}
