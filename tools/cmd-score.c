/* cmd-score.c — `btf score RESULT.exr --truth DIR.btf.d`: a scan's result
 * against ground truth, in the DESIGN §1 metrics, streamed by view
 * (btf_score_stored, tools/db.c); the output says when median(truth) came
 * from a subsample of views. Exit 0 when scored, 1 on unreadable or
 * mismatched input, 2 on bad usage. */
#include "tools/btf-tool.h"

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
  btf_factor_free(&f);
  return 0;
}
