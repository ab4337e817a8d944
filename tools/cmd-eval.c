/* cmd-eval.c — `btf eval`: the driver. Folds over the class's database,
 * bases trained and cached per fold, each paradigm run (eval-paradigms.c)
 * on the held-out sample, the unknown-sample and class-choice parts
 * (eval-unknown.c, eval-classes.c), renderings, then the report
 * (eval-report.c). What each paradigm measures is eval-paradigms.c's header;
 * eval-private.h is what the three files share.
 */
#include "tools/eval-private.h"
#include "tools/btf-mpi.h"
#include "tools/eval-classes.h"
#include "tools/eval-unknown.h"
#include "tools/plot.h"
#include "config/config.h"

#include <errno.h>
#include <getopt.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdarg.h>
#include <stddef.h>
#include <sys/stat.h>
#include <unistd.h>

static const double ns_ratio[N_NS] = {100.0 * 11 / 1024, 200.0 * 11 / 1024, 400.0 * 11 / 1024};
#define MAX_K 12

/* snprintf for paths: vsnprintf, so the compiler does not guess at
 * truncation; a truncated path is cut, and --out is limited to 2048 chars
 * so none is. */
void eval_pathf(char *buf, size_t n, const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(buf, n, fmt, ap);
  va_end(ap);
}





row_t *eval_rows_add(rows_t *R)
{
  if (R->n == R->cap) {
    /* a report of a few hundred rows: out of memory here is the machine's,
     * and every caller fills the row at once, so say so and stop */
    const int cap = R->cap ? 2 * R->cap : 64;
    row_t *nr = realloc(R->r, sizeof(row_t) * cap);
    if (!nr) {
      fprintf(stderr, "btf eval: out of memory for %d report rows\n", cap);
      exit(1);
    }
    R->r = nr;
    R->cap = cap;
  }
  row_t *r = &R->r[R->n++];
  memset(r, 0, sizeof *r);
  r->est_err = r->proxy_err = r->proxy_log = r->expected = NAN;
  r->pick = -1;
  return r;
}



static void step_done(ctx_t *c, double w)
{
  c->done += w;
  btf_progress_update(&c->prog, c->done);
}

int eval_score(ctx_t *c, row_t *r)
{
  return btf_metrics_compute(c->truth.m, c->xh, (size_t)c->n_lv * c->n_tx, &r->m);
}

/* Captures the whole schedule: Y and mask are allocated here. */
int eval_capture(ctx_t *c, btf_schedule_t *sch, float **Y, uint8_t **mask,
                   btf_error_t *err)
{
  size_t n = (size_t)sch->n_steps * c->rig->n_cam * c->n_tx;
  *Y = malloc(sizeof(float) * n);
  *mask = malloc(n);
  if (!*Y || !*mask) return btf_error_set(err, BTF_ENOMEM, "eval: out of memory for frames");
  long retakes = 0;
  int rc = btf_plank_capture(&c->plan, &c->truth, sch, c->seed, c->noise_free, *Y, *mask,
                             &retakes, err);
  c->retakes += retakes;
  c->last_retakes = retakes;
  return rc;
}

void eval_fill_time(ctx_t *c, row_t *r, const btf_plank_time_t *t)
{
  r->retakes = c->last_retakes;
  r->steps = t->steps;
  r->frames = t->frames;
  r->exposure_sum_s = t->exposure_sum_s;
  r->rig_time_s = t->total_s;
}

int eval_all_samples(const btf_rig_t *rig, const btf_code_t *code, btf_sample_t **s)
{
  int n = rig->n_rot * code->n_pat;
  *s = malloc(sizeof **s * n);
  if (!*s) return -1;
  for (int r = 0; r < rig->n_rot; r++)
    for (int p = 0; p < code->n_pat; p++) (*s)[r * code->n_pat + p] = (btf_sample_t){r, p};
  return n;
}

/* ---- bases, cached per fold ---------------------------------------------- */
static int meta_materials_match(const char *meta, const btf_db_t *train)
{
  json_t *j = meta ? json_loads(meta, 0, NULL) : NULL;
  json_t *mats = j ? json_object_get(j, "materials") : NULL;
  /* a basis cached before the weight model (no "weights") is retrained */
  const char *w = j ? json_string_value(json_object_get(j, "weights")) : NULL;
  int ok = json_is_array(mats) && (int)json_array_size(mats) == train->n && w &&
           !strcmp(w, "auto");
  for (int i = 0; ok && i < train->n; i++) {
    const char *nm = json_string_value(json_object_get(json_array_get(mats, i), "name"));
    ok = nm && !strcmp(nm, train->name[i]);
  }
  json_decref(j);
  return ok;
}

static int get_basis(const char *cache, const btf_db_t *train, const char *hold, int c, int d,
                     btf_factor_t *f, btf_error_t *err)
{
  char path[4096];
  eval_pathf(path, sizeof path, "%s/basis-c%d-d%d-without-%s.exr", cache, c, d, hold);
  if (btf_path_exists(path) && !btf_factor_read(path, f, NULL)) {
    if (f->d == d && meta_materials_match(f->meta_json, train)) return 0;
    btf_factor_free(f);
  }
  btf_train_opts_t to;
  btf_train_opts_product(&to);
  to.wlra.rank = c;
  to.dims = d;
  int rc = btf_train_db(train, &to, f, NULL, err);
  if (!rc) rc = btf_factor_write(path, f, err);
  return rc;
}

static int get_logbasis(const char *cache, const btf_db_t *train, const char *hold, int d,
                        btf_logbasis_t *lb, btf_error_t *err)
{
  char path[4096];
  eval_pathf(path, sizeof path, "%s/logbasis-d%d-without-%s.exr", cache, d, hold);
  btf_factor_t f;
  if (btf_path_exists(path) && !btf_factor_read(path, &f, NULL)) {
    int rc = f.d == d ? btf_logbasis_from_factor(&f, lb, NULL) : 0;
    btf_factor_free(&f);
    if (rc == 1) return 0;
  }
  int rc = btf_train_logbasis_db(train, d, lb, err);
  if (!rc) rc = btf_logbasis_to_factor(lb, train->path[0], &f, err);
  if (!rc) {
    /* the train list goes into meta too, so a stale cache is detected */
    rc = btf_factor_write(path, &f, err);
    btf_factor_free(&f);
  }
  return rc;
}

/* The exposure planner's prediction, as btfd's defaults build it: sim's
 * brightness table of every code the eval runs, over the training BTFs
 * (tables[i] for codes[i]); *vmax the brightest finite training entry. */
static int training_tables(const btf_db_t *train, const btf_rig_t *rig,
                           const btf_code_t *const *codes, int n_codes, double low_frac,
                           btf_expo_table_t *tables, double *vmax, btf_error_t *err)
{
  *vmax = 0;
  int rc = 0;
  for (int i = 0; i < n_codes && !rc; i++)
    rc = btf_expo_table_init(&tables[i], codes[i]->name, rig->n_rot, codes[i]->n_pat, train->n,
                             err);
  for (int m = 0; m < train->n && !rc; m++) {
    btf_data_t b;
    rc = btf_store_load(train->path[m], &b, err);
    if (rc) break;
    if (!btf_rig_equal(&b.rig, rig))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: not the eval's rig", train->name[m]);
    for (size_t k = 0; !rc && k < (size_t)b.n_lv * b.n_tx; k++)
      if (isfinite(b.m[k]) && b.m[k] > *vmax) *vmax = b.m[k];
    for (int i = 0; i < n_codes && !rc; i++)
      rc = btf_expo_table_fold(&tables[i], rig, codes[i]->P, &b, low_frac, err);
    btf_data_free(&b);
  }
  return rc;
}

/* ---- renderings ----------------------------------------------------------- */
static int render_pairs(const char *out, const btf_rig_t *rig, const float *truth,
                        const float *p4, const float *p4l, const float *p2, const char *hold,
                        int n_s, btf_error_t *err)
{
  int n_tx = btf_rig_n_tx(rig), w = rig->width, h = rig->height;
  int pairs[3][3] = {{0, rig->n_cam / 2, 0},
                     {rig->n_rot / 3, rig->n_cam - 1, rig->n_led / 2},
                     {(2 * rig->n_rot) / 3, 0, rig->n_led - 1}};
  /* row 1 the pictures, row 2 each reconstruction's relative error against
   * the truth (the truth's own cell left empty) */
  uint8_t *img[8] = {0};
  int rc = 0;
  for (int k = 0; k < 8; k++)
    if (k != 4 && !(img[k] = malloc((size_t)w * h * 3)))
      rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  int scale = 256 / (w > h ? w : h);
  if (scale < 1) scale = 1;
  for (int q = 0; q < 3 && !rc; q++) {
    int lv = btf_rig_lv(rig, pairs[q][0], pairs[q][1], pairs[q][2]);
    const float *src[4] = {truth + (size_t)lv * n_tx, p4 + (size_t)lv * n_tx,
                           p4l + (size_t)lv * n_tx, p2 + (size_t)lv * n_tx};
    double med = btf_median_f(src[0], n_tx);
    double expo = med > 0 ? 1.0 / (4 * med) : 1.0;
    for (int k = 0; k < 4; k++) btf_tonemap_srgb8(src[k], (size_t)w * h, expo, img[k]);
    for (int k = 1; k < 4; k++) btf_relerr_heat_rgb8(src[0], src[k], (size_t)w * h, img[4 + k]);
    char path[4096], cap[256], l4[64], l4l[64];
    eval_pathf(path, sizeof path, "%s/render-%d.png", out, q + 1);
    snprintf(cap, sizeof cap, "%s, rotation %d, camera %d, LED %d", hold, pairs[q][0],
             pairs[q][1], pairs[q][2]);
    snprintf(l4, sizeof l4, "paradigm 4 (n_s %d)", n_s);
    snprintf(l4l, sizeof l4l, "4L, same frames");
    const char *labels[8] = {"truth", l4, l4l, "paradigm 2",
                             NULL, "its relative error", "its relative error",
                             "its relative error"};
    rc = btf_plot_image_grid(path, 2, 4, (const uint8_t *const *)img, w, h, scale, labels, cap,
                             "relative error |estimate - truth| / truth (mean over RGB)", err);
  }
  for (int k = 0; k < 8; k++) free(img[k]);
  return rc;
}

static int k_list(int n_led, int k_smatrix, int *K)
{
  static const int base[] = {1, 2, 3, 5, 20, 50};
  int n = 0;
  for (int i = 0; i < 6; i++) {
    int k = base[i] >= 20 ? (int)lround(base[i] * n_led / 198.0) : base[i];
    if (k < 1 || k >= k_smatrix || k > n_led) continue;
    int dup = 0;
    for (int j = 0; j < n; j++) dup |= K[j] == k;
    if (!dup) K[n++] = k;
  }
  return n;
}

/* btfd's default schedule for the fold: the S-matrix at n_s = ceil(1.5 d /
 * n_cam), selected on the fold's basis (daemon/defaults.c's rule). */
static int default_schedule(ctx_t *c, const btf_code_t *smat, btf_schedule_t *out,
                            btf_error_t *err)
{
  const int n_def = (int)ceil(1.5 * c->d / c->rig->n_cam);
  btf_sample_t *ds = malloc(sizeof *ds * (size_t)n_def);
  double kd;
  int rc = ds ? eval_select_samples(c, c->U, c->sigma, c->d, smat, n_def, ds, &kd, err)
              : btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  if (!rc) rc = btf_plank_schedule(&c->plan, smat, ds, n_def, out, err);
  free(ds);
  return rc;
}

/* btf_plan_select_fn over eval_select_samples: the fold's basis */
typedef struct {
  ctx_t *c;
  const btf_code_t *code;
} fb_sel_t;

static int fb_select(void *user, int n_s, btf_sample_t *s, double *lambda, double *kappa,
                     btf_error_t *err)
{
  fb_sel_t *f = user;
  *lambda = 0;
  return eval_select_samples(f->c, f->c->U, f->c->sigma, f->c->d, f->code, n_s, s, kappa, err);
}

/* btfd's fallback extension for the fold (docs/quality.md): the default
 * schedule, then 3 n_def samples of code fb selected on the fold's basis,
 * in BTF_EVAL_FALLBACK_PASSES turntable passes (patterns/plan.h
 * btf_plan_fallback, btfd's plan). *budget_s: BTF_EVAL_FALLBACK_BUDGET x
 * the default's predicted rig time, where the scans are cut as btfd's
 * executor cuts them. */
static int fallback_schedule(ctx_t *c, const btf_schedule_t *dsch, const btf_code_t *fb,
                             btf_schedule_t *out, double *budget_s, btf_error_t *err)
{
  btf_plank_time_t td;
  btf_schedule_t fsch = {0};
  int rc = btf_plank_time(&c->plan, dsch, dsch->n_steps, &td, err);
  if (rc) return rc;
  *budget_s = BTF_EVAL_FALLBACK_BUDGET * td.total_s;
  fb_sel_t fs = {c, fb};
  rc = btf_plan_fallback(&c->plan, fb, dsch, 3 * dsch->n_steps, BTF_EVAL_FALLBACK_PASSES,
                         fb_select, &fs, &fsch, out, err);
  btf_sched_free(&fsch);
  return rc;
}

/* --classes, one fold: the fold's default leather schedule (what a scan
 * starts on), a held-out sample of each class through it, fitted on each
 * class's log basis (leather's is the fold's; the other classes' are
 * trained without their own held-out sample, chosen by the fold rule). */
static int classes_fold(ctx_t *c, const btf_code_t *smat, const char *cache, const char *db_dir,
                        int folds, int f, uint64_t seed, int noise_free, btf_ecl_t *ecl,
                        btf_error_t *err)
{
  btf_schedule_t dsch = {0};
  btf_logbasis_t lbk[BTF_ECL_NCLASS];
  btf_data_t held[BTF_ECL_NCLASS];
  memset(lbk, 0, sizeof lbk);
  memset(held, 0, sizeof held);
  int rc = default_schedule(c, smat, &dsch, err);
  const btf_logbasis_t *lb[BTF_ECL_NCLASS];
  lb[0] = &c->lb;
  for (int k = 1; k < BTF_ECL_NCLASS; k++) lb[k] = &lbk[k];
  for (int k = 1; !rc && k < BTF_ECL_NCLASS; k++) {
    btf_db_t all = {0}, train = {0};
    rc = btf_db_list(db_dir, btf_ecl_class[k], NULL, &all, err);
    if (!rc && all.n < 3)
      rc = btf_error_set(err, BTF_ENOTFOUND, "%s holds %d %s samples: --classes needs 3",
                         db_dir, all.n, btf_ecl_class[k]);
    const char *hold = NULL;
    if (!rc) {
      const int fk = folds < all.n ? folds : all.n;
      hold = all.name[all.n - 1 - (int)((long)(f % fk) * all.n / fk)];
      const char *ex[2] = {hold, NULL};
      rc = btf_db_list(db_dir, btf_ecl_class[k], ex, &train, err);
    }
    if (!rc) rc = get_logbasis(cache, &train, hold, c->d, &lbk[k], err);
    for (int i = 0; !rc && i < all.n; i++)
      if (!strcmp(all.name[i], hold)) rc = btf_store_load(all.path[i], &held[k], err);
    btf_db_free(&train);
    btf_db_free(&all);
  }
  for (int k = 0; !rc && k < BTF_ECL_NCLASS; k++)
    rc = btf_eval_classes_sample(&c->plan, lb, &dsch, k ? &held[k] : &c->truth, k, f,
                                 seed ^ (0xc1a55ULL * (k + 1)), noise_free, ecl, err);
  for (int k = 1; k < BTF_ECL_NCLASS; k++) {
    btf_logbasis_free(&lbk[k]);
    btf_data_free(&held[k]);
  }
  btf_sched_free(&dsch);
  return rc;
}

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf eval --preset tiny|small [--db DIR] [--out DIR] [--folds N] "
          "[--noise-free] [--seed S] [--holdout NAME,...] [--unknown-only] [--fallback-only]\n"
          "                 [--class C]\n"
          "Leave-one-out over a class's database: dense, fully multiplexed, sparse log-basis,\n"
          "sparse multiplexed (the paper) and early-stopped acquisitions, a sweep of LEDs per\n"
          "pattern K and the planner's pick; error against simulated rig time.\n"
          "  --class C    the class: leather (default), fabric, metal or broad; the unknown-sample\n"
          "               sets run beside leather only (cross-class is relative to it)\n"
          "  --db DIR     the class's database (default: OUT/db, synthesised when missing)\n"
          "  --out DIR    results (default eval-PRESET)\n"
          "  --folds N    held-out leathers, evenly spaced from the last (default: all for\n"
          "               tiny; 2 for small, since each fold trains a basis on 11 leathers,\n"
          "               ~5 min per fold on 2 vCPUs)\n"
          "  --noise-free capture without photon and read noise (still quantised)\n"
          "  --holdout A,B  hold out exactly these leathers (overrides --folds)\n"
          "  --seed S     database and noise seed (default 1)\n"
          "  --unknown-only  only btfd's default scan of the unknown samples, its estimate\n"
          "               and early stop (unknown.md; no eval.md, no paradigms)\n"
          "  --fallback-only  --unknown-only without the early stop and the 3x schedule:\n"
          "               the default scan and the fallback extension (fallback.md)\n"
          "  --classes    only the class choice from the frames: a held-out sample of each\n"
          "               built-in class per fold, fitted on each class's log basis (classes.md)\n");
}

static int eval_main(int argc, char **argv, int mpi_rank, int mpi_size);

/* ---- folds over MPI ranks ------------------------------------------------
 * Under mpirun rank r runs the folds f with f % size == r; each fold is
 * seeded by itself alone, so its rows are the ones one process makes. At
 * the end every rank's rows (plain structs, sent as bytes) come to rank 0,
 * which puts them in fold order, as one process appends them, and writes
 * the reports. */

/* n items of `size` bytes at *items (malloc'd, *n of them), every rank's
 * concatenated on rank 0 and put in fold order (the int at fold_off in
 * each item), the order within a fold kept; cap > 0: at most cap kept, as
 * one process stops appending there. Other ranks: *items untouched. */
static int merge_items(void **items, int *n, size_t size, size_t fold_off, int folds, int cap,
                       int rank, int rc_local, btf_error_t *err)
{
  void *all = NULL;
  size_t n_all = 0;
  int rc = btf_mpi_gather_bytes(*items, (size_t)*n * size, &all, &n_all, rc_local, err);
  if (rc || rank) return rc;
  const size_t cnt = n_all / size;
  char *sorted = malloc(n_all ? n_all : 1);
  if (!sorted) {
    free(all);
    return btf_error_set(err, BTF_ENOMEM, "eval: out of memory merging the ranks' rows");
  }
  size_t k = 0;
  for (int f = 0; f < folds; f++)
    for (size_t i = 0; i < cnt; i++) {
      int fi;
      memcpy(&fi, (char *)all + i * size + fold_off, sizeof fi);
      if (fi != f || (cap > 0 && k == (size_t)cap)) continue;
      memcpy(sorted + k * size, (char *)all + i * size, size);
      k++;
    }
  free(all);
  free(*items);
  *items = sorted;
  *n = (int)k;
  return 0;
}

/* a fixed array of a struct into a malloc'd one and back, for merge_items */
static int merge_fixed(void *arr, int *n, size_t size, size_t fold_off, int folds, int cap,
                       int rank, int rc_local, btf_error_t *err)
{
  void *tmp = malloc((size_t)(*n ? *n : 1) * size);
  if (!tmp && !rc_local) rc_local = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  if (tmp) memcpy(tmp, arr, (size_t)*n * size);
  int m = tmp ? *n : 0;
  int rc = merge_items(&tmp, &m, size, fold_off, folds, cap, rank, rc_local, err);
  if (!rc && !rank) {
    memcpy(arr, tmp, (size_t)m * size);
    *n = m;
  }
  free(tmp);
  return rc;
}

static int mpi_merge(rows_t *R, btf_unk_t *u, btf_ecl_t *ecl, int folds, int rank, int size,
                     int rc_local, btf_error_t *err)
{
  void *p = R->r;
  int rc = merge_items(&p, &R->n, sizeof(row_t), offsetof(row_t, fold), folds, 0, rank,
                       rc_local, err);
  R->r = p, R->cap = R->n;
  p = u->r;
  if (!rc)
    rc = merge_items(&p, &u->n, sizeof(btf_unk_row_t), offsetof(btf_unk_row_t, fold), folds, 0,
                     rank, 0, err);
  u->r = p, u->cap = u->n;
  p = ecl->r;
  if (!rc)
    rc = merge_items(&p, &ecl->n, sizeof(btf_ecl_row_t), offsetof(btf_ecl_row_t, fold), folds,
                     0, rank, 0, err);
  ecl->r = p, ecl->cap = ecl->n;
  if (!rc)
    rc = merge_fixed(u->stop, &u->n_stop, sizeof u->stop[0], offsetof(btf_unk_stop_t, fold),
                     folds, BTF_UNK_MAX_STOP, rank, 0, err);
  if (!rc)
    rc = merge_fixed(u->ext, &u->n_ext, sizeof u->ext[0], offsetof(btf_unk_row_t, fold), folds,
                     BTF_UNK_MAX_EXT, rank, 0, err);
  if (!rc)
    rc = merge_fixed(u->fb, &u->n_fb, sizeof u->fb[0], offsetof(btf_unk_row_t, fold), folds,
                     BTF_UNK_MAX_EXT, rank, 0, err);
  /* the calibration points with their folds, as one struct */
  typedef struct {
    int fold;
    btf_simscan_point_t pt;
  } cal_t;
  cal_t cal[BTF_UNK_MAX_CAL];
  int n_cal = u->n_cal;
  for (int i = 0; i < n_cal; i++) cal[i].fold = u->cal_fold[i], cal[i].pt = u->cal[i];
  if (!rc)
    rc = merge_fixed(cal, &n_cal, sizeof cal[0], offsetof(cal_t, fold), folds, BTF_UNK_MAX_CAL,
                     rank, 0, err);
  if (!rc && !rank) {
    for (int i = 0; i < n_cal; i++) u->cal_fold[i] = cal[i].fold, u->cal[i] = cal[i].pt;
    u->n_cal = n_cal;
  }
  /* each fold's calibration from the rank that ran it */
  void *all = NULL;
  size_t n_all = 0;
  if (!rc) rc = btf_mpi_gather_bytes(u->est, sizeof u->est, &all, &n_all, 0, err);
  if (!rc && !rank && n_all == (size_t)size * sizeof u->est)
    for (int f = 0; f < folds && f < BTF_UNK_MAX_FOLDS; f++)
      memcpy(&u->est[f], (char *)all + (size_t)(f % size) * sizeof u->est + f * sizeof u->est[0],
             sizeof u->est[0]);
  free(all);
  return rc;
}

int cmd_eval(int argc, char **argv) { return btf_mpi_main("eval", argc, argv, eval_main); }

static int eval_main(int argc, char **argv, int mpi_rank, int mpi_size)
{
  const char *preset = NULL, *db_dir = NULL, *out = NULL;
  int folds = 0, noise_free = 0, unknown_only = 0, classes = 0, fallback_only = 0;
  uint64_t seed = 1;
  static const struct option opts[] = {
    {"preset", required_argument, 0, 'p'}, {"db", required_argument, 0, 'D'},
    {"out", required_argument, 0, 'o'},    {"folds", required_argument, 0, 'f'},
    {"noise-free", no_argument, 0, 'n'},   {"seed", required_argument, 0, 's'},
    {"holdout", required_argument, 0, 'H'},
    {"unknown-only", no_argument, 0, 'U'}, {"class", required_argument, 0, 'C'},
    {"classes", no_argument, 0, 'K'},      {"fallback-only", no_argument, 0, 'F'},
    {"help", no_argument, 0, 'h'},         {0, 0, 0, 0}};
  int ch;
  optind = 1;
  const char *holdout = NULL;
  const char *cls = "leather";
  while ((ch = getopt_long(argc, argv, "p:D:o:f:ns:H:UC:KFh", opts, NULL)) != -1) {
    switch (ch) {
    case 'p': preset = optarg; break;
    case 'D': db_dir = optarg; break;
    case 'o': out = optarg; break;
    case 'f': if (btf_opt_int("--folds", optarg, 1, 1000, &folds)) return 2; break;
    case 'n': noise_free = 1; break;
    case 'H': holdout = optarg; break;
    case 'U': unknown_only = 1; break;
    case 'F': unknown_only = fallback_only = 1; break;
    case 'C': cls = optarg; break;
    case 'K': classes = 1; break;
    case 's': if (btf_opt_u64("--seed", optarg, &seed)) return 2; break;
    case 'h': usage(stdout); return 0;
    default: usage(stderr); return 2;
    }
  }
  if (out && strlen(out) > 2048) {
    fprintf(stderr, "btf eval: --out path longer than 2048 characters\n");
    return 2;
  }
  if (!preset || (strcmp(preset, "tiny") && strcmp(preset, "small"))) {
    fprintf(stderr, "btf eval: --preset tiny|small is required\n");
    return 2;
  }
  if (btf_sim_class_default_count(cls) <= 0) {
    fprintf(stderr, "btf eval: --class %s: expected leather, fabric, metal or broad\n", cls);
    return 2;
  }
  const int leather = !strcmp(cls, "leather");
  if ((unknown_only || classes) && !leather) {
    fprintf(stderr, "btf eval: --unknown-only and --classes run beside leather only\n");
    return 2;
  }
  if (unknown_only && classes) {
    fprintf(stderr, "btf eval: --unknown-only or --classes, not both\n");
    return 2;
  }
  eval_class = cls;
  char outbuf[4096], cache[4096], dbbuf[4096], sdir[4096], path[4096];
  if (!out) {
    eval_pathf(outbuf, sizeof outbuf, "eval-%s", preset);
    out = outbuf;
  }
  btf_error_t err = {0};
  double t_start = btf_now_s();
  eval_pathf(cache, sizeof cache, "%s/cache", out);
  eval_pathf(sdir, sizeof sdir, "%s/schedules", out);
  if (btf_mkdir_p(cache, &err) || btf_mkdir_p(sdir, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    return 1;
  }
  btf_rig_t rig = {0};
  char where[4096];
  if (btf_config_rig_load(preset, &rig, where, sizeof where, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    return 1;
  }
  btf_cam_model_t cam;
  btf_timing_t tim;
  if (btf_config_rig_phys_load(preset, &cam, &tim, where, sizeof where, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    btf_rig_free(&rig);
    return 1;
  }
  int rc = 0;
  btf_db_t all = {0};
  if (!db_dir) {
    eval_pathf(dbbuf, sizeof dbbuf, "%s/db", out);
    db_dir = dbbuf;
    /* the class's database, and with --classes the other classes' beside it;
     * under mpirun rank 0 writes it and the others wait for it */
    int src = 0;
    for (int k = 0; k < (classes ? BTF_ECL_NCLASS : 1) && mpi_rank == 0 && !src; k++) {
      const char *kc = k ? btf_ecl_class[k] : cls;
      const int want = btf_sim_class_default_count(kc);
      btf_db_t have = {0};
      const int enough = !btf_db_list(db_dir, kc, NULL, &have, NULL) && have.n >= want;
      btf_db_free(&have);
      if (enough) continue;
      fprintf(stderr, "btf eval: synthesising %d %s samples (%s) into %s\n", want, kc, preset,
              db_dir);
      src = btf_sim_synth_db(db_dir, &rig, kc, want, seed, BTF_PIXEL_FLOAT, &err);
    }
    if (mpi_size > 1) src = btf_mpi_agree(src, &err);
    if (src) {
      fprintf(stderr, "btf eval: %s\n", err.msg);
      btf_rig_free(&rig);
      return 1;
    }
  }
  if (btf_db_list(db_dir, cls, NULL, &all, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    btf_rig_free(&rig);
    return 1;
  }
  if (all.n < 3) {
    fprintf(stderr, "btf eval: %s holds %d %s samples; leave-one-out needs at least 3\n",
            db_dir, all.n, cls);
    btf_db_free(&all);
    btf_rig_free(&rig);
    return 1;
  }
  if (!folds) folds = strcmp(preset, "tiny") ? 2 : all.n;
  if (folds > all.n) folds = all.n;
  /* held-out entries: --holdout names them, else folds evenly spaced from the last */
  int hold_idx[1000];
  if (holdout) {
    folds = 0;
    char list[4096];
    snprintf(list, sizeof list, "%s", holdout);
    for (char *sv, *t = strtok_r(list, ",", &sv); t; t = strtok_r(NULL, ",", &sv)) {
      int h;
      for (h = 0; h < all.n && strcmp(all.name[h], t); h++);
      if (h == all.n || folds == 1000) {
        fprintf(stderr, "btf eval: --holdout: no %s sample '%s' in %s\n", cls, t, db_dir);
        btf_db_free(&all);
        btf_rig_free(&rig);
        return 2;
      }
      hold_idx[folds++] = h;
    }
  } else {
    for (int f = 0; f < folds; f++) hold_idx[f] = all.n - 1 - (int)((long)f * all.n / folds);
  }
  int ns[N_NS];
  for (int q = 0; q < N_NS; q++) ns[q] = (int)lround(ns_ratio[q] * rig.dims_d / rig.n_cam);
  btf_code_t smat, ident;
  btf_code_smatrix(rig.n_led, &smat, NULL);
  btf_code_identity(rig.n_led, &ident, NULL);
  int Ks[MAX_K], nK = k_list(rig.n_led, smat.k_max, Ks), nKc = nK;
  btf_code_t kcode[MAX_K];
  for (int i = 0; i < nKc; i++)
    if ((rc = btf_code_klimited(rig.n_led, Ks[i], 7, &kcode[i], &err))) {
      fprintf(stderr, "btf eval: %s\n", err.msg);
      return 1;
    }
  /* the arcs after the circulant codes (patterns.h says why) */
  static const int arc_k[] = {2, 5, 10};
  for (int i = 0; i < 3 && nK < MAX_K; i++) {
    if (arc_k[i] >= smat.k_max || arc_k[i] > rig.n_led) continue;
    Ks[nK] = arc_k[i];
    if ((rc = btf_code_arc(&rig, arc_k[i], &kcode[nK++], &err))) {
      fprintf(stderr, "btf eval: %s\n", err.msg);
      return 1;
    }
  }
  fprintf(stderr, "btf eval: %s rig (%s), %d %s samples in %s, %d fold(s), n_s = %d %d %d, "
                  "K sweep of %d codes (%d circulant, %d arcs) + %s\n",
          preset, where, all.n, cls, db_dir, folds, ns[0], ns[1], ns[2], nK, nKc, nK - nKc,
          smat.name);
  if (mpi_size > 1)
    fprintf(stderr, "btf eval: rank %d of %d: folds %d, %d + %d, ... of %d\n", mpi_rank,
            mpi_size, mpi_rank, mpi_rank, mpi_size, folds);

  rows_t R = {0};
  btf_unk_t unk = {0};
  btf_ecl_t ecl = {0};
  ctx_t c = {0};
  c.rig = &rig;
  c.seed = seed;
  c.noise_free = noise_free;
  c.n_lv = btf_rig_n_lv(&rig);
  c.n_tx = btf_rig_n_tx(&rig);
  size_t nn = (size_t)c.n_lv * c.n_tx;
  /* the codes the eval plans exposures for, each with its brightness table */
  const btf_code_t *tcodes[MAX_K + 2];
  int n_tcodes = 0;
  tcodes[n_tcodes++] = &ident;
  tcodes[n_tcodes++] = &smat;
  for (int i = 0; i < nK; i++) tcodes[n_tcodes++] = &kcode[i];
  btf_expo_table_t tables[MAX_K + 2];
  memset(tables, 0, sizeof tables);
  c.xh = btf_alloc(sizeof(float) * nn);
  float *keep4 = btf_alloc(sizeof(float) * nn), *keep2 = btf_alloc(sizeof(float) * nn);
  float *keep4l = btf_alloc(sizeof(float) * nn);
  /* work units for the ETA: training dominates */
  double per_fold = unknown_only || classes ? 40 + 2 + 20
                                 : 40 + 2 + 2 + 2 + N_NS * (5 + 2 * nK + 1 + 2 * (1 + nK - nKc)) +
                                       (leather ? 20 : 0);
  /* --classes holds out fold f's sample f % count of each other class, and
   * caches the basis trained without it: two ranks would write one file
   * at once once folds pass a class's count */
  for (int k = 1; classes && mpi_size > 1 && k < BTF_ECL_NCLASS; k++) {
    btf_db_t kd = {0};
    if (!btf_db_list(db_dir, btf_ecl_class[k], NULL, &kd, NULL) && folds > kd.n) {
      fprintf(stderr, "btf eval: --classes under mpirun: %d folds for %d %s samples; use at "
              "most %d, or run it in one process\n", folds, kd.n, btf_ecl_class[k], kd.n);
      btf_db_free(&kd);
      return 2;
    }
    btf_db_free(&kd);
  }
  int my_folds = 0;
  for (int f = 0; f < folds; f++) my_folds += f % mpi_size == mpi_rank;
  btf_progress_begin(&c.prog, "eval", my_folds * per_fold);
  char holds[1024] = "";
  for (int f = 0; f < folds && !rc; f++) {
    int h = hold_idx[f];
    const char *hold = all.name[h];
    snprintf(holds + strlen(holds), sizeof holds - strlen(holds), "%s%s", f ? ", " : "", hold);
    if (f % mpi_size != mpi_rank) continue; /* another rank's */
    const char *ex[2] = {hold, NULL};
    btf_db_t train;
    if ((rc = btf_db_list(db_dir, cls, ex, &train, &err))) break;
    btf_factor_t basis;
    rc = get_basis(cache, &train, hold, rig.rank_c, rig.dims_d, &basis, &err);
    step_done(&c, 40);
    if (!rc) rc = get_logbasis(cache, &train, hold, basis.d, &c.lb, &err);
    for (int i = 0; i < n_tcodes; i++) btf_expo_table_free(&tables[i]);
    if (!rc)
      rc = training_tables(&train, &rig, tcodes, n_tcodes, btf_expo_opts_default().low_frac,
                           tables, &c.train_max, &err);
    c.prior_n = (double)train.n * c.n_tx;
    btf_data_t proxy = {0};
    if (!rc) rc = btf_store_load(train.path[0], &proxy, &err);
    if (!rc) rc = btf_store_load(all.path[h], &c.truth, &err);
    if (rc) {
      btf_db_free(&train);
      break;
    }
    if (!btf_rig_equal(&c.truth.rig, &rig)) {
      rc = btf_error_set(&err, BTF_EMISMATCH, "%s: not the %s rig", hold, preset);
      break;
    }
    step_done(&c, 2);
    c.U = basis.U;
    c.sigma = basis.sigma;
    c.d = basis.d;
    c.V = btf_alloc(sizeof(float) * (size_t)c.d * c.n_tx);
    btf_plan_init(&c.plan, &rig, c.U, c.d);
    c.plan.cam = cam;
    c.plan.timing = tim;
    c.proxy = &proxy;
    c.plan.tables = tables;
    c.plan.n_tables = n_tcodes;
    /* can the frames choose the class? (--classes only; eval-classes.h) */
    if (classes) {
      rc = classes_fold(&c, &smat, cache, db_dir, folds, f, seed, noise_free, &ecl, &err);
      step_done(&c, 20);
    }
    /* the paradigms (skipped with --unknown-only and --classes) */
    if (!unknown_only && !classes) {
      row_t *r = eval_rows_add(&R);
      r->paradigm = P_DENSE;
      r->fold = f;
      snprintf(r->holdout, sizeof r->holdout, "%s", hold);
      eval_pathf(path, sizeof path, "%s/fold%d-p1.json", sdir, f);
      rc = eval_run_dense(&c, r, path, &err);
      step_done(&c, 1);
      double demux = NAN;
      if (!rc) {
        r = eval_rows_add(&R);
        r->paradigm = P_FULLMUX;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        eval_pathf(path, sizeof path, "%s/fold%d-p2.json", sdir, f);
        btf_schedule_t sch2;
        float *Y2 = NULL;
        uint8_t *M2 = NULL;
        rc = eval_run_fullmux(&c, r, &demux, path, &sch2, &Y2, &M2, &err);
        if (!rc && f == 0) memcpy(keep2, c.xh, sizeof(float) * nn);
        BTF_INFO("eval", "%s: paradigm 2 demultiplexed (before projection) mean relative %.4f",
                 hold, demux);
        step_done(&c, 1);
        /* 2L: every frame of paradigm 2 fitted in the log basis, the most a
         * multiplexed capture gives it (the floor under 4L's error). As the
         * 4L K sweep but at lambda LOGMUX_LAMBDA_FULL: gamma picked on the proxy (a
         * row in a bright sum is measured but not pinned down, so the shrink
         * still matters; at `tiny` the MAP had 16x the projection's mean
         * relative error). Each fit has every sample's rows: minutes. */
        if (!rc) {
          double l2 = LOGMUX_LAMBDA_FULL, g2 = -1;
          rc = eval_run_logmux(&c, &R, R.n - 1, &sch2, Y2, M2, &l2, &g2, 0, &err);
          if (!rc) R.r[R.n - 1].paradigm = P_LOGMUX_FULL;
          btf_sched_free(&sch2);
          free(Y2);
          free(M2);
          step_done(&c, 2);
        }
      }
      /* the best each basis allows: the held-out BTF projected in the basis's
       * own metric (weighted for rel-L2, log space for the log basis) */
      for (int b = 0; b < 2 && !rc; b++) {
        r = eval_rows_add(&R);
        r->paradigm = P_PROJ;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        snprintf(r->code, sizeof r->code, "%s", b ? "log basis" : "rel-L2 basis");
        double t0 = btf_now_s();
        if (b == 0) {
          rc = btf_project_metrics(&basis, &c.truth, NULL, NULL, &r->m, NULL, NULL, &err);
        } else {
          rc = btf_logbasis_project(&c.lb, c.truth.m, c.n_tx, c.xh, &err);
          if (!rc) rc = eval_score(&c, r);
        }
        r->compute_s = btf_now_s() - t0;
        r->kappa = 1;
      }
      btf_sample_t *cs[MAX_K + 1][N_NS] = {{0}};
      for (int q = 0; q < N_NS && !rc; q++) {
        r = eval_rows_add(&R);
        r->paradigm = P_LOGSPARSE;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        rc = eval_run_logsparse(&c, &ident, ns[q], r, &err);
        step_done(&c, 1);
        if (rc) break;
        r = eval_rows_add(&R);
        r->paradigm = P_PAPER;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        btf_schedule_t sch = {0};
        float *Y = NULL;
        uint8_t *mk = NULL;
        if (!(cs[nK][q] = malloc(sizeof(btf_sample_t) * ns[q]))) {
          rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
          break;
        }
        eval_pathf(path, sizeof path, "%s/fold%d-p4-ns%d.json", sdir, f, ns[q]);
        rc = eval_run_sparse(&c, &smat, ns[q], cs[nK][q], r, path, &sch, &Y, &mk, &err);
        if (!rc && f == 0 && q == N_NS - 1) memcpy(keep4, c.xh, sizeof(float) * nn);
        step_done(&c, 1);
        if (rc) break;
        int p4i = R.n - 1;
        double lam4 = -1, gam4 = 0;
        rc = eval_run_logmux(&c, &R, p4i, &sch, Y, mk, &lam4, &gam4, 0, &err);
        if (!rc && f == 0 && q == N_NS - 1) memcpy(keep4l, c.xh, sizeof(float) * nn);
        if (!rc) rc = eval_expected(&c, &smat, &sch, &R.r[R.n - 1], &err);
        step_done(&c, 1);
        if (rc) {
          btf_sched_free(&sch);
          free(Y);
          free(mk);
          break;
        }
        r = eval_rows_add(&R);
        r->paradigm = P_ONLINE;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        r->kappa = R.r[p4i].kappa; /* paradigm 4's selection */
        rc = eval_run_online(&c, &sch, Y, mk, r, &err);
        /* key for aggregation: the schedule it stopped in */
        eval_pathf(r->code, sizeof r->code, "%s n_s %d", smat.name, ns[q]);
        r->K = ns[q];
        btf_sched_free(&sch);
        free(Y);
        free(mk);
        step_done(&c, 1);
        /* the turntable budget: every other rotation, the first half turn, the
         * first three quarters (the arc whose travel brings the fixed overhead
         * under what a 1/30 rig-time ratio allows at `small`, docs/rig-model.md) */
        for (int v = 0; v < 3 && !rc && rig.n_rot >= 2; v++) {
          unsigned char *ok = calloc((size_t)rig.n_rot, 1);
          btf_sample_t *ts = malloc(sizeof(btf_sample_t) * ns[q]);
          if (!ok || !ts) {
            rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
          } else {
            int n_ok = 0;
            for (int k = 0; k < rig.n_rot; k++)
              n_ok += ok[k] = v == 0 ? k % 2 == 0 : v == 1 ? 2 * k < rig.n_rot : 4 * k < 3 * rig.n_rot;
            if (n_ok * smat.n_pat >= ns[q]) {
              r = eval_rows_add(&R);
              r->paradigm = P_TURN;
              r->fold = f;
              snprintf(r->holdout, sizeof r->holdout, "%s", hold);
              c.rot_allowed = ok;
              btf_schedule_t tsch;
              float *tY = NULL;
              uint8_t *tmk = NULL;
              rc = eval_run_sparse(&c, &smat, ns[q], ts, r, NULL, &tsch, &tY, &tmk, &err);
              c.rot_allowed = NULL;
              if (v == 0)
                snprintf(r->turn, sizeof r->turn, "every 2nd rotation (%d)", n_ok);
              else if (v == 1)
                snprintf(r->turn, sizeof r->turn, "half turn (%d rotations)", n_ok);
              else
                snprintf(r->turn, sizeof r->turn, "3/4 turn (%d rotations)", n_ok);
              eval_pathf(r->code, sizeof r->code, "%.24s %s", smat.name, r->turn);
              if (!rc) {
                rc = eval_run_logmux(&c, &R, R.n - 1, &tsch, tY, tmk, &lam4, &gam4, 0, &err);
                btf_sched_free(&tsch);
                free(tY);
                free(tmk);
              }
            }
          }
          free(ok);
          free(ts);
        }
        step_done(&c, 1);
        int l4k0 = R.n; /* the 4L K-sweep rows of this n_s start after the first sweep row */
        for (int i = 0; i < nK && !rc; i++) {
          r = eval_rows_add(&R);
          r->paradigm = P_KSWEEP;
          r->fold = f;
          snprintf(r->holdout, sizeof r->holdout, "%s", hold);
          if (!(cs[i][q] = malloc(sizeof(btf_sample_t) * ns[q]))) {
            rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
            break;
          }
          btf_schedule_t ksch;
          float *kY = NULL;
          uint8_t *kmk = NULL;
          rc = eval_run_sparse(&c, &kcode[i], ns[q], cs[i][q], r, NULL, &ksch, &kY, &kmk, &err);
          step_done(&c, 1);
          if (rc) break;
          double kl = -1, kg = -1;
          rc = eval_run_logmux(&c, &R, R.n - 1, &ksch, kY, kmk, &kl, &kg, 1, &err);
          if (!rc) R.r[R.n - 1].paradigm = P_LOGMUX_K;
          if (!rc) rc = eval_expected(&c, &kcode[i], &ksch, &R.r[R.n - 1], &err);
          btf_sched_free(&ksch);
          free(kY);
          free(kmk);
          step_done(&c, 1);
        }
        if (rc) break;
        /* 4D: the S-matrix and the arcs designed for the basis (issue 25),
         * beside their κ selections above */
        for (int i = -1; i < nK && !rc; i++) {
          const btf_code_t *dc = i < 0 ? &smat : &kcode[i];
          if (i >= 0 && strncmp(dc->name, "arc", 3)) continue;
          rc = eval_run_design(&c, &R, dc, ns[q], &err);
          if (!rc) R.r[R.n - 1].fold = f;
          if (!rc) snprintf(R.r[R.n - 1].holdout, sizeof R.r[0].holdout, "%s", hold);
          step_done(&c, 2);
        }
        if (rc) break;
        /* the 4L planner: the K rule (btf_plank_pick) on the proxy log-RMSE
         * of the 4L fits of this n_s (the K sweep's, the designed codes' and
         * the S-matrix's, every rotation; plan-k.h says why log-RMSE), time
         * the schedule's prediction */
        {
          const row_t *cand4[2 * MAX_K + 4];
          int nc4 = 0;
          for (int i = l4k0; i < R.n; i++)
            if ((R.r[i].paradigm == P_LOGMUX_K || R.r[i].paradigm == P_DESIGN) &&
                nc4 < 2 * MAX_K + 3)
              cand4[nc4++] = &R.r[i];
          const row_t *s4 = NULL;
          for (int i = R.n - 1; i >= 0; i--) /* this fold's */
            if (R.r[i].paradigm == P_LOGMUX && R.r[i].fold == f && R.r[i].n_s == ns[q] &&
                !R.r[i].turn[0]) {
              s4 = &R.r[i];
              break;
            }
          if (s4) cand4[nc4++] = s4;
          double pe[2 * MAX_K + 4], pt[2 * MAX_K + 4];
          for (int i = 0; i < nc4; i++) pe[i] = cand4[i]->proxy_log, pt[i] = cand4[i]->planned_s;
          int pk = btf_plank_pick(pe, pt, nc4, 0);
          if (pk >= 0) {
            row_t copy = *cand4[pk];
            r = eval_rows_add(&R);
            *r = copy;
            /* a designed pick says so: its code is also a K-sweep row's */
            if (copy.paradigm == P_DESIGN)
              snprintf(r->code + strlen(r->code), sizeof r->code - strlen(r->code), " designed");
            r->paradigm = P_LOGMUX_PLAN;
            r->pick = pk;
            BTF_INFO("eval", "%s n_s %d: the 4L planner picks %s (proxy log-RMSE %.4f, mean "
                     "relative %.4f)", hold, ns[q], r->code, r->proxy_log, r->proxy_err);
          }
        }
        /* planner */
        btf_plank_cand_t cand[MAX_K + 1];
        for (int i = 0; i <= nK; i++)
          cand[i] = (btf_plank_cand_t){i < nK ? &kcode[i] : &smat, cs[i][q], ns[q]};
        int pick = -1;
        double t0 = btf_now_s(), pe_k[MAX_K + 1];
        rc = btf_plank_choose(&c.plan, c.U, c.sigma, c.d, &proxy, cand, nK + 1, 0, seed ^ 0x5eed,
                              pe_k, NULL, &pick, &err);
        double t_plan = btf_now_s() - t0;
        step_done(&c, 1);
        if (rc) break;
        /* each candidate's held-out result is its sweep (or paradigm 4) row:
         * the prediction goes beside it, for the report's proxy_agreement,
         * and the pick's is copied as the planner's row */
        int held[MAX_K + 1];
        for (int i = 0; i <= nK; i++) {
          held[i] = eval_candidate_row(&R, f, ns[q], cand[i].code->name);
          if (held[i] >= 0) R.r[held[i]].proxy_log = pe_k[i];
        }
        const btf_code_t *pc = cand[pick].code;
        if (held[pick] >= 0) {
          row_t copy = R.r[held[pick]];
          r = eval_rows_add(&R);
          *r = copy;
          r->paradigm = P_PLAN;
          r->pick = pick;
          r->compute_s = t_plan;
        }
        BTF_INFO("eval", "%s n_s %d: planner picks %s (%.1f s)", hold, ns[q], pc->name, t_plan);
      }
      for (int i = 0; i <= nK; i++)
        for (int q = 0; q < N_NS; q++) free(cs[i][q]);
      if (!rc && f == 0) {
        rc = render_pairs(out, &rig, c.truth.m, keep4, keep4l, keep2, hold, ns[N_NS - 1], &err);
      }
    }
    /* btfd's default scan of samples the database does not hold, beside
     * this fold's held-out leather (tools/eval-unknown.h) */
    if (!rc && leather && !classes) {
      const int n_def = (int)ceil(1.5 * c.d / rig.n_cam);
      btf_schedule_t dsch = {0};
      double kd;
      rc = default_schedule(&c, &smat, &dsch, &err);
      if (!rc)
        rc = btf_eval_unknown_fold(&c.plan, &c.lb, c.U, c.sigma, c.d, &dsch, &c.truth, &proxy,
                                   f, seed, noise_free, &unk, &err);
      /* early stop has room only on a schedule longer than the default
       * (whose d rows come at 2/3 of it): one 3x as long */
      btf_sample_t *ls = rc ? NULL : malloc(sizeof *ls * (size_t)(3 * n_def));
      btf_schedule_t lsch = {0};
      if (!rc && !ls) rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
      if (!rc && !fallback_only) {
        rc = eval_select_samples(&c, c.U, c.sigma, c.d, &smat, 3 * n_def, ls, &kd, &err);
        if (!rc) rc = btf_plank_schedule(&c.plan, &smat, ls, 3 * n_def, &lsch, &err);
        if (!rc)
          rc = btf_eval_unknown_stop(&c.plan, &c.lb, c.U, c.sigma, c.d, &lsch, 1, 1, &c.truth,
                                     &proxy, f, seed, noise_free, &unk, &err);
        /* the same samples in two turntable passes: every prefix past the
         * first pass has seen every rotation (patterns.h passes) */
        btf_schedule_t psch = {0};
        if (!rc) rc = btf_plank_schedule_passes(&c.plan, &smat, ls, 3 * n_def, 2, &psch, &err);
        if (!rc)
          rc = btf_eval_unknown_stop(&c.plan, &c.lb, c.U, c.sigma, c.d, &psch, 2, 0, &c.truth,
                                     &proxy, f, seed, noise_free, &unk, &err);
        btf_sched_free(&psch);
      }
      /* the fallback extension: the default schedule, then arcs */
      btf_code_t fb;
      btf_schedule_t fsch = {0};
      int have_fb = 0;
      double fb_budget = 0;
      if (!rc && !(rc = btf_code_from_spec(BTF_EVAL_FALLBACK_CODE, &rig, &fb, &err))) {
        have_fb = 1;
        rc = fallback_schedule(&c, &dsch, &fb, &fsch, &fb_budget, &err);
      }
      if (!rc)
        rc = btf_eval_unknown_fallback(&c.plan, &c.lb, c.U, c.sigma, c.d, &fsch, &c.truth,
                                       &proxy, f, dsch.n_steps, fb_budget, seed, noise_free,
                                       &unk, &err);
      btf_sched_free(&fsch);
      if (have_fb) btf_code_free(&fb);
      if (!rc && mpi_size == 1) rc = btf_eval_unknown_write(out, &unk, &err);
      step_done(&c, 20);
      btf_sched_free(&lsch);
      free(ls);
      btf_sched_free(&dsch);
    }
    if (!rc && f + 1 < folds && !unknown_only && !classes && mpi_size == 1)
      rc = eval_write_outputs(out, preset, f + 1, folds, holds, &R, ns, btf_now_s() - t_start,
                         noise_free, &err);
    btf_free(c.V);
    c.V = NULL;
    btf_plan_free(&c.plan);
    btf_logbasis_free(&c.lb);
    btf_factor_free(&basis);
    btf_data_free(&c.truth);
    btf_data_free(&proxy);
    btf_db_free(&train);
  }
  btf_progress_end(&c.prog);
  if (mpi_size > 1) {
    /* every rank's rows to rank 0, in fold order; the failed rank's reason
     * is in its own output */
    int mr = mpi_merge(&R, &unk, &ecl, folds, mpi_rank, mpi_size, rc, &err);
    if (!rc) rc = mr;
    if (!rc && mpi_rank) {
      fprintf(stderr, "btf eval: rank %d: its %d fold(s) went to rank 0 in %.1f s\n", mpi_rank,
              my_folds, btf_now_s() - t_start);
      goto done;
    }
    if (!rc && leather && !classes) rc = btf_eval_unknown_write(out, &unk, &err);
  }
  if (!rc) {
    if (classes)
      rc = btf_eval_classes_write(out, preset, &ecl, &err);
    else if (!unknown_only)
      rc = eval_write_outputs(out, preset, folds, folds, holds, &R, ns, btf_now_s() - t_start,
                         noise_free, &err);
    eval_pathf(path, sizeof path, "%s/%s.md", out,
          classes ? "classes" : unknown_only ? "unknown" : "eval");
    FILE *md = rc ? NULL : fopen(path, "r");
    char buf[4096];
    size_t k;
    while (md && (k = fread(buf, 1, sizeof buf, md)) > 0) fwrite(buf, 1, k, stdout);
    if (md) fclose(md);
  }
  if (rc) fprintf(stderr, "btf eval: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
done:
  free(R.r);
  btf_eval_unknown_free(&unk);
  btf_eval_classes_free(&ecl);
  for (int i = 0; i < n_tcodes; i++) btf_expo_table_free(&tables[i]);
  btf_free(c.xh);
  btf_free(keep4);
  btf_free(keep4l);
  btf_free(keep2);
  for (int i = 0; i < nK; i++) btf_code_free(&kcode[i]);
  btf_code_free(&smat);
  btf_code_free(&ident);
  btf_db_free(&all);
  btf_rig_free(&rig);
  fprintf(stderr, "btf eval: %.1f s\n", btf_now_s() - t_start);
  return rc ? 1 : 0;
}
