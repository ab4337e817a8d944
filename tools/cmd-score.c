/* cmd-score.c — `btf score RESULT.exr --truth DIR.btf.d`: a scan's result
 * against ground truth, in the DESIGN §1 metrics, streamed by view
 * (btf_score_stored, tools/db.c); the output says when median(truth) came
 * from a subsample of views. Exit 0 when scored, 1 on unreadable or
 * mismatched input, 2 on bad usage. */
#include "tools/btf-tool.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The result's own quality flags (btfd's final solve writes them: the
 * capture's saturation and retakes, the fit's clamps, unconverged texels,
 * level and held-out check, and the verdict), so a score is read beside
 * what the product said of its result. */
static void print_quality(const char *meta)
{
  json_t *j = meta ? json_loads(meta, 0, NULL) : NULL, *q = json_object_get(j, "quality");
  if (!json_is_object(q)) {
    printf("quality: the result carries no quality flags\n");
    json_decref(j);
    return;
  }
  printf("quality: %s; saturated %lld, retakes %lld, clamped %lld, unconverged texels %lld, "
         "level %.3g, held-out frame log residual %.3g\n",
         json_string_value(json_object_get(q, "verdict")),
         (long long)json_integer_value(json_object_get(q, "saturated")),
         (long long)json_integer_value(json_object_get(q, "retakes")),
         (long long)json_integer_value(json_object_get(q, "clamped")),
         (long long)json_integer_value(json_object_get(q, "unconverged_texels")),
         json_number_value(json_object_get(q, "level")),
         json_number_value(json_object_get(q, "heldout_frame_log_residual")));
  json_t *e = json_object_get(q, "estimated_log_rmse");
  if (json_is_number(e))
    printf("estimated log-RMSE %.3f (btfd's calibrated estimate; the score above is the truth's)"
           "\n", json_number_value(e));
  else
    printf("estimated log-RMSE: none (the schedule has no calibration)\n");
  json_t *w = json_object_get(q, "warnings");
  for (size_t i = 0; i < json_array_size(w); i++)
    printf("warning: %s\n", json_string_value(json_array_get(w, i)));
  json_decref(j);
}

int cmd_score(int argc, char **argv)
{
  const char *res = NULL, *truth = NULL;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) {
      printf("usage: btf score RESULT.exr --truth DIR.btf.d\n"
             "Scores a factorised result against the ground-truth BTF (mean relative error,\n"
             "log-RMSE, relative RMSE, median relative error, tone-mapped PSNR) and prints\n"
             "the result's quality flags.\n");
      return 0;
    }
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
  btf_metrics_t m;
  int stride = 1;
  if (btf_factor_read(res, &f, &err) || btf_score_stored(&f, truth, &m, &stride, &err)) {
    fprintf(stderr, "btf score: %s: %s\n", res, err.msg);
    btf_factor_free(&f);
    return 1;
  }
  if (stride > 1)
    printf("median(truth) over every %d-th view\n", stride);
  btf_print_metrics(stdout, "result vs truth", &m);
  print_quality(f.meta_json);
  btf_factor_free(&f);
  return 0;
}
