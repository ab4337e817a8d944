/* eval-classes.h — `btf eval --classes`: can the frames choose the class?
 *
 * The rule measured ("class": "auto"): fit each class's log
 * basis to the frames and take the class whose held-out frame residual
 * (btfd's held-out check, simscan/simscan.h btf_simscan_logfit) is lowest.
 * Per fold, a held-out sample of every built-in class (leather, fabric, metal,
 * broad: the classes btfd's class auto compares) goes
 * through the product's path: the fold's default leather schedule (the
 * schedule an auto scan starts on), the executor's auto exposure with its
 * noise, then btfd's final log fit on each class's log basis (trained
 * without the held-out samples). Recorded per sample: each class's
 * held-out residual and true log-RMSE, on the whole schedule and on its
 * first steps (what choosing early costs in rig time).
 */
#ifndef BTF_TOOLS_EVAL_CLASSES_H
#define BTF_TOOLS_EVAL_CLASSES_H

#include "simscan/simscan.h"
#include "tools/plan-k.h"

#define BTF_ECL_NCLASS 4
/* the first BTF_ECL_NDEFAULT classes are the ones btfd's class auto
 * compares by default ([defaults] auto_exclude = broad); the report's main
 * tables are theirs, and a last section adds broad to the choice */
#define BTF_ECL_NDEFAULT 3
#define BTF_ECL_NPREFIX 3
extern const char *const btf_ecl_class[BTF_ECL_NCLASS];

typedef struct btf_ecl_row {
  int fold, truth;             /* the sample's class (index into btf_ecl_class) */
  char sample[64];
  int steps[BTF_ECL_NPREFIX];  /* the prefixes, the whole schedule last */
  double rig_s[BTF_ECL_NPREFIX];
  double ho[BTF_ECL_NPREFIX][BTF_ECL_NCLASS];  /* held-out frame residual per class */
  double e[BTF_ECL_NPREFIX][BTF_ECL_NCLASS];   /* true log-RMSE per class */
} btf_ecl_row_t;

typedef struct btf_ecl {
  btf_ecl_row_t *r;
  int n, cap;
} btf_ecl_t;

/* One held-out sample B of class `truth` through sched, fitted on each of
 * the classes' log bases lb[BTF_ECL_NCLASS], into a new row. */
int btf_eval_classes_sample(const btf_plan_t *plan, const btf_logbasis_t *const *lb,
                            const btf_schedule_t *sched, const btf_data_t *B, int truth,
                            int fold, uint64_t seed, int noise_free, btf_ecl_t *out,
                            btf_error_t *err);
/* OUT/classes.md (the confusion matrix, the cost of a wrong choice, the
 * prefixes) and OUT/classes.csv. */
int btf_eval_classes_write(const char *out, const char *preset, const btf_ecl_t *e,
                           btf_error_t *err);
void btf_eval_classes_free(btf_ecl_t *e);

#endif
