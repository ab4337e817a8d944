/* cmd-score.c — `btf score RESULT.exr --truth DIR.btf.d`: a scan's result
 * against ground truth, in the DESIGN §1 metrics.
 *
 * B^ = U V is expanded one view at a time and compared with the stored
 * BTF's view, so a `paper` result (5 GB expanded) is scored in the memory
 * of one view. The metrics' eps needs median(truth) up front: it is taken
 * over every view when the BTF has at most 2^26 entries, else over every
 * k-th view (k chosen to stay under that), which the output says.
 * Exit 0 when scored, 1 on unreadable or mismatched input. */
#include "tools/btf-tool.h"

#include <cblas.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int cmd_score(int argc, char **argv)
{
  const char *res = NULL, *truth = NULL;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--truth") && i + 1 < argc)
      truth = argv[++i];
    else if (argv[i][0] != '-' && !res)
      res = argv[i];
    else {
      res = NULL;
      break;
    }
  }
  if (!res || !truth) {
    fprintf(stderr, "usage: btf score RESULT.exr --truth DIR.btf.d\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_factor_t f = {0};
  btf_store_t *st = NULL;
  float *blk = NULL, *hat = NULL, *samp = NULL;
  btf_metrics_acc_t *acc = NULL;
  int rc = 1;
  if (btf_factor_read(res, &f, &err) || btf_store_open(truth, &st, &err)) {
    fprintf(stderr, "btf score: %s\n", err.msg);
    goto out;
  }
  if (!f.V) {
    fprintf(stderr, "btf score: %s is a bare basis, not a result (no coefficients part)\n", res);
    goto out;
  }
  const btf_rig_t *rig = btf_store_rig(st);
  if (!btf_rig_equal(rig, &f.rig) || f.n_tx != btf_rig_n_tx(rig)) {
    fprintf(stderr, "btf score: %s and %s have different rig geometries\n", res, truth);
    goto out;
  }
  int nl = rig->n_led, ntx = f.n_tx, nview = btf_rig_n_view(rig);
  size_t vsz = (size_t)nl * ntx;
  blk = malloc(vsz * sizeof(float));
  hat = malloc(vsz * sizeof(float));
  int stride = 1;
  while ((size_t)(nview / stride) * vsz > ((size_t)1 << 26))
    stride++;
  size_t ns = (size_t)((nview + stride - 1) / stride) * vsz, k = 0;
  samp = malloc(ns * sizeof(float));
  if (!blk || !hat || !samp) {
    fprintf(stderr, "btf score: out of memory\n");
    goto out;
  }
  for (int v = 0; v < nview; v += stride) {
    if (btf_store_read_view(st, v / rig->n_cam, v % rig->n_cam, blk, &err)) {
      fprintf(stderr, "btf score: %s\n", err.msg);
      goto out;
    }
    memcpy(samp + k, blk, vsz * sizeof(float));
    k += vsz;
  }
  double med = btf_median_f(samp, k);
  acc = btf_metrics_acc_new(med);
  if (!acc) {
    fprintf(stderr, "btf score: out of memory\n");
    goto out;
  }
  for (int v = 0; v < nview; v++) {
    int rot = v / rig->n_cam, cam = v % rig->n_cam;
    if (btf_store_read_view(st, rot, cam, blk, &err)) {
      fprintf(stderr, "btf score: %s\n", err.msg);
      goto out;
    }
    const float *u = f.U + (size_t)btf_rig_lv(rig, rot, cam, 0) * f.d;
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nl, ntx, f.d, 1.0f, u, f.d, f.V,
                ntx, 0.0f, hat, ntx);
    btf_metrics_acc_add(acc, blk, hat, vsz);
  }
  btf_metrics_t m;
  btf_metrics_acc_finish(acc, &m);
  acc = NULL;
  if (stride > 1)
    printf("median(truth) over every %d-th view\n", stride);
  btf_print_metrics(stdout, "result vs truth", &m);
  rc = 0;
out:
  if (acc) {
    btf_metrics_t m;
    btf_metrics_acc_finish(acc, &m);
  }
  free(blk);
  free(hat);
  free(samp);
  if (st)
    btf_store_close(st, NULL);
  btf_factor_free(&f);
  return rc;
}
