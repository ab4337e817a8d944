/* test-sim-db.c — the database at `small`: render time of the 12 leathers
 * (printed, not asserted: timings belong to benchmarks on a shared machine),
 * dynamic range (max / min over every entry) >= 1e4 for every leather and
 * metal sample and at the fabric median, >= FABRIC_DR_MIN for every fabric
 * (>= 1e4 without the interreflection term for those below 1e4), and
 * per-class brightness. With
 * core's store built (BTF_SIM_TEST_STORE) it also times btf_sim_synth_db
 * with writing, and checks that a stored sample reads back bit-exact. */
#define _XOPEN_SOURCE 700
#include "sim/sim.h"
#include "tests/check.h"

#include <ftw.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* Pale deep plain weaves stay below 1e4: the lit flanks of the neighbouring
 * yarns face the shadowed ones (a one-bounce view-factor estimate fills them
 * even more than the model's term), as a white cloth under grazing light is
 * filled in a real capture, and the fibres' grazing sheen, bright on the
 * long flat floats of a twill, is spread over the steep crimp of a plain
 * weave (texel peaks 0.12-0.18 of an LED). Measured 1.96e3 for the palest
 * of the 8 (fabric-06; 2.65e3 fabric-05). */
#define FABRIC_DR_MIN 1.5e3
/* ... and only the fill: a fabric short of 1e4 rendered without the
 * interreflection term must reach 1e4, i.e. its relief casts full shadows
 * at grazing light (measured 1.0e5 and 4.7e4 for the two short ones, with
 * the fibre lobe). A weave too shallow to shadow, or
 * a shadow that stays soft all the way down, fails here. */
#define FABRIC_DR_NO_FILL 1e4

/* k-th smallest of a[0..n) (reorders a). */
static float select_k(float *a, size_t n, size_t k)
{
  size_t lo = 0, hi = n - 1;
  while (lo < hi) {
    float piv = a[lo + (hi - lo) / 2];
    size_t i = lo, j = hi;
    while (i <= j) {
      while (a[i] < piv) i++;
      while (a[j] > piv) j--;
      if (i <= j) {
        float t = a[i]; a[i] = a[j]; a[j] = t;
        i++;
        if (j == 0) break;
        j--;
      }
    }
    if (k <= j) hi = j;
    else if (k >= i) lo = i;
    else break;
  }
  return a[k];
}

static double select_k_d(double *a, int n, int k)
{
  for (int i = 1; i < n; i++)
    for (int j = i; j > 0 && a[j - 1] > a[j]; j--) {
      double t = a[j]; a[j] = a[j - 1]; a[j - 1] = t;
    }
  return a[k];
}

#ifdef BTF_SIM_TEST_STORE
static int rm_one(const char *p, const struct stat *st, int flag, struct FTW *f)
{
  return remove(p);
}
#endif

int main(void)
{
  btf_rig_t rig;
  btf_error_t err = {0};
  if (btf_rig_preset(&rig, "small", &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  size_t N = (size_t)btf_rig_n_lv(&rig) * btf_rig_n_tx(&rig);
  float *tmp = malloc(N * sizeof(float));
  for (int ci = 0; ci < btf_sim_class_count(); ci++) {
    const char *cls = btf_sim_class_name(ci);
    int n = btf_sim_class_default_count(cls);
    /* broad: its first 6 here (all 12 span 1.8e6-3.1e9 at small, measured
     * once; test-sim checks all 12 at tiny), to keep the suite's time */
    if (!strcmp(cls, "broad")) n = 6;
    double drs[64] = {0};
    int n_hdr = 0, is_fabric = !strcmp(cls, "fabric");
    double t_cls = 0, dr_min = INFINITY, dr_max = 0, mean_sum = 0, med_sum = 0;
    for (int k = 0; k < n; k++) {
      btf_data_t b;
      double t0 = btf_now_s();
      int rc = btf_sim_render(&rig, cls, btf_sim_sample_seed(cls, 1, k), &b, &err);
      double dt = btf_now_s() - t0;
      CHECK_MSG(rc == 0, "%s", err.msg);
      if (rc) continue;
      t_cls += dt;
      double mn = INFINITY, mx = 0, sum = 0;
      for (size_t i = 0; i < N; i++) {
        mn = fmin(mn, b.m[i]);
        mx = fmax(mx, b.m[i]);
        sum += b.m[i];
      }
      memcpy(tmp, b.m, N * sizeof(float));
      double med = select_k(tmp, N, N / 2), dr = mx / mn;
      /* HDR (1e4) for every sample: the lowest LED ring, 8 degrees above
       * the sample, gives even shallow pale grain full shadows. */
      double need = is_fabric ? FABRIC_DR_MIN : 1e4;
      CHECK_MSG(mn > 0 && dr >= need, "%s-%02d: min %.3g, dynamic range %.3g < %.3g", cls, k, mn,
                dr, need);
      n_hdr += dr >= 1e4;
      if (is_fabric && dr < 1e4) {
        btf_sim_params_t p;
        btf_data_t c;
        CHECK(btf_sim_params_draw(cls, btf_sim_sample_seed(cls, 1, k), &p, &err) == 0);
        p.interrefl = 0;
        rc = btf_sim_render_params(&rig, &p, &c, &err);
        CHECK_MSG(rc == 0, "%s", err.msg);
        if (!rc) {
          double mn0 = INFINITY, mx0 = 0;
          for (size_t i = 0; i < N; i++) {
            mn0 = fmin(mn0, c.m[i]);
            mx0 = fmax(mx0, c.m[i]);
          }
          CHECK_MSG(mn0 > 0 && mx0 / mn0 >= FABRIC_DR_NO_FILL,
                    "%s-%02d: without interreflection min %.3g, dynamic range %.3g < %.3g "
                    "(the shortfall is not the fill)", cls, k, mn0, mx0 / mn0, FABRIC_DR_NO_FILL);
          fprintf(stderr, "small %s-%02d: without interreflection min %.3g, dynamic range %.3g\n",
                  cls, k, mn0, mx0 / mn0);
          btf_data_free(&c);
        }
      }
      drs[k] = dr;
      fprintf(stderr, "small %s-%02d: %.2f s  mean %.4f  median %.4f  max %.3g  dynamic range %.3g\n",
              cls, k, dt, sum / N, med, mx, dr);
      dr_min = fmin(dr_min, dr);
      dr_max = fmax(dr_max, dr);
      mean_sum += sum / N;
      med_sum += med;
      btf_data_free(&b);
    }
    fprintf(stderr,
            "small %s: %d samples in %.1f s (render, in memory); dynamic range %.3g .. %.3g; "
            "mean brightness %.4f, median %.4f (averaged over samples)\n",
            cls, n, t_cls, dr_min, dr_max, mean_sum / n, med_sum / n);
    double dr_med = select_k_d(drs, n, n / 2);
    CHECK_MSG(dr_med >= 1e4, "%s: median dynamic range %.3g", cls, dr_med);
    fprintf(stderr, "small %s: %d of %d samples with dynamic range >= 1e4\n", cls, n_hdr, n);
  }
  free(tmp);

#ifdef BTF_SIM_TEST_STORE
  char dir[] = "/tmp/btf-sim-db-XXXXXX";
  if (!mkdtemp(dir)) {
    perror("mkdtemp");
    return 1;
  }
  double t0 = btf_now_s();
  /* 4 leathers: the store round trip of leather-03 is what is checked; the
   * renders above already cover every sample */
  int rc = btf_sim_synth_db(dir, &rig, "leather", 4, 1, BTF_PIXEL_FLOAT, &err);
  double dt = btf_now_s() - t0;
  CHECK_MSG(rc == 0, "synth_db: %s", err.msg);
  fprintf(stderr, "small: 4 leathers rendered and written (FLOAT) in %.1f s\n", dt);
  if (!rc) {
    char path[256];
    struct stat st;
    snprintf(path, sizeof path, "%s/leather-04.btf.d", dir);
    CHECK_MSG(stat(path, &st) != 0, "synth_db wrote a fifth leather for count 4");
    snprintf(path, sizeof path, "%s/leather-03.btf.d", dir);
    btf_data_t a, b;
    rc = btf_store_load(path, &a, &err);
    CHECK_MSG(rc == 0, "load: %s", err.msg);
    if (!rc) {
      CHECK(btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, 3), &b, &err) == 0);
      CHECK(!memcmp(a.m, b.m, N * sizeof(float)));
      CHECK(a.provenance_json && strstr(a.provenance_json, "leather"));
      btf_data_free(&a);
      btf_data_free(&b);
    }
  }
  nftw(dir, rm_one, 16, FTW_DEPTH | FTW_PHYS);
#else
  fprintf(stderr, "small: core store not built; synth_db with writing not timed\n");
#endif
  btf_rig_free(&rig);
  return check_result("test-sim-db");
}
