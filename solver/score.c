/* score.c — a result against its ground truth, and the rows of a result.
 *
 * One rule for what a result predicts (btf_result_rows): btf score, btf
 * render, btf reconstruct's report and btfd's console all draw and score a
 * result through it, so a picture and a score describe the same numbers.
 * The score streams the truth by view (btf_score_stored in solver.h). */
#include "solver/solver.h"

#include <cblas.h>
#include <stdlib.h>
#include <string.h>

int btf_result_rows(const btf_factor_t *f, const btf_logresult_t *lr, int lv0, int n,
                    float *out, btf_error_t *err)
{
  if (!f->V)
    return btf_error_set(err, BTF_EINVAL, "a bare basis, not a result (no coefficients part)");
  if (lv0 < 0 || n < 0 || lv0 + n > f->n_lv)
    return btf_error_set(err, BTF_ERANGE, "rows %d..%d outside the result's %d", lv0, lv0 + n - 1,
                         f->n_lv);
  if (lr) return btf_logresult_rows(f, lr, lv0, n, out, err);
  if (n > 0)
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n, f->n_tx, f->d, 1.0f,
                f->U + (size_t)lv0 * f->d, f->d, f->V, f->n_tx, 0.0f, out, f->n_tx);
  return 0;
}

int btf_score_stored(const btf_factor_t *f, const char *truth, btf_metrics_t *m,
                     int *median_stride, btf_error_t *err)
{
  if (!f->V)
    return btf_error_set(err, BTF_EINVAL, "a bare basis, not a result (no coefficients part)");
  btf_store_t *st = NULL;
  btf_logresult_t lr;
  int is_log = btf_logresult_from_factor(f, &lr, err);
  if (is_log < 0) return is_log;
  int rc = btf_store_open(truth, &st, err);
  if (rc) {
    btf_logresult_free(&lr);
    return rc;
  }
  const btf_rig_t *rig = btf_store_rig(st);
  if (!btf_rig_equal(rig, &f->rig) || f->n_tx != btf_rig_n_tx(rig)) {
    btf_store_close(st, NULL);
    btf_logresult_free(&lr);
    return btf_error_set(err, BTF_EMISMATCH, "%s has another rig geometry than the result", truth);
  }
  int nl = rig->n_led, ntx = f->n_tx, nview = btf_rig_n_view(rig);
  size_t vsz = (size_t)nl * ntx;
  int stride = 1;
  while ((size_t)(nview / stride) * vsz > ((size_t)1 << 26))
    stride++;
  size_t ns = (size_t)((nview + stride - 1) / stride) * vsz, k = 0;
  float *samp = malloc(ns * sizeof(float)), *blk = malloc(vsz * sizeof(float)),
        *hat = malloc(vsz * sizeof(float));
  btf_metrics_acc_t *acc = NULL;
  if (!samp || !blk || !hat) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory scoring against %s", truth);
    goto out;
  }
  for (int v = 0; v < nview && !rc; v += stride, k += vsz)
    rc = btf_store_read_view(st, v / rig->n_cam, v % rig->n_cam, samp + k, err);
  if (rc) goto out;
  /* btf_median_f copies, so samp still holds the views in order: with
   * stride 1 it is the whole truth and nothing is read twice. */
  if (!(acc = btf_metrics_acc_new(btf_median_f(samp, k)))) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory scoring against %s", truth);
    goto out;
  }
  for (int v = 0; v < nview; v++) {
    int rot = v / rig->n_cam, cam = v % rig->n_cam;
    const float *x = samp + (size_t)v * vsz;
    if (stride > 1) {
      if ((rc = btf_store_read_view(st, rot, cam, blk, err))) goto out;
      x = blk;
    }
    const int lv0 = btf_rig_lv(rig, rot, cam, 0);
    if ((rc = btf_result_rows(f, is_log ? &lr : NULL, lv0, nl, hat, err))) goto out;
    btf_metrics_acc_add(acc, x, hat, vsz);
  }
  btf_metrics_acc_finish(acc, m);
  acc = NULL;
  if (median_stride) *median_stride = stride;
out:
  if (acc) {
    btf_metrics_t dummy;
    btf_metrics_acc_finish(acc, &dummy);
  }
  free(samp);
  free(blk);
  free(hat);
  btf_store_close(st, NULL);
  btf_logresult_free(&lr);
  return rc;
}
