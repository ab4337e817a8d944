/* plan-fallback.c — the fallback extension's steps (plan.h
 * btf_plan_fallback). Cost: one selection (FAST at `small`, 54 arcs: its
 * greedy phase 1-3 s plus the exchanges the caller's cap allows) and one
 * schedule build. */
#include "patterns/plan.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int btf_plan_fallback(btf_plan_t *p, const btf_code_t *code, const btf_schedule_t *def, int n,
                      int passes, btf_plan_select_fn select, void *user, btf_schedule_t *fb,
                      btf_schedule_t *un, btf_error_t *err)
{
  memset(fb, 0, sizeof *fb);
  memset(un, 0, sizeof *un);
  if (!select || n < 1 || passes < 1)
    return btf_error_set(err, BTF_EINVAL, "fallback plan: needs a selection, n >= 1 and "
                         "passes >= 1 (%d, %d)", n, passes);
  btf_sample_t *s = malloc(sizeof *s * (size_t)n);
  if (!s) return btf_error_set(err, BTF_ENOMEM, "fallback plan: out of memory");
  double lambda = 0, kappa = 0;
  int rc = select(user, n, s, &lambda, &kappa, err);
  if (!rc) {
    btf_sched_opts_t so;
    btf_plan_sched_opts(p, &so);
    so.passes = passes;
    rc = btf_sched_build(p->rig, code, s, n, lambda, kappa, def->basis_fp, &so, fb, err);
    if (rc && p->last_err.msg[0])
      rc = btf_error_set(err, rc, "fallback plan: %s (%s)", err ? err->msg : "schedule",
                         p->last_err.msg);
  }
  if (!rc) rc = btf_sched_append(def, fb, un, err);
  /* the union through the timing model: the turntable's move from the
   * default's last rotation to the fallback's first included */
  if (!rc) rc = btf_plan_schedule_time(&p->timing, un, NULL, &un->predicted_s, err);
  if (!rc && !isfinite(un->predicted_s))
    rc = btf_error_set(err, BTF_ENUMERIC, "fallback plan: the timing model refused a step");
  if (rc) btf_sched_free(fb), btf_sched_free(un);
  free(s);
  return rc;
}
