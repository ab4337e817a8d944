/* wlra.c — placeholder; the solver lands in the next commit. */
#include "solver/solver.h"
#include <string.h>

void btf_wlra_opts_default(btf_wlra_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->method = BTF_WLRA_FAST;
  o->rank = 32;
  o->max_iter = 15;
  o->floor_rel = 1e-3;
  o->seed = 1;
}
