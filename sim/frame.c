/* frame.c — one sample rendered through the camera model (sim.h).
 *
 * Model: the true image of camera c under drive levels w is
 *   truth[c][col] = sum_led w[led] * B[(rot, c, led)][col]
 * (LED irradiance is linear in drive; drive 1 is the BTF's unit). Each
 * exposure of it goes through btf_cam_expose, and the bracket is merged by
 * core's btf_hdr_merge with the camera's own noise record. Camera c draws
 * from xoshiro256** seeded with splitmix-mixed (seed, c), so frames do not
 * depend on which other cameras were rendered in the same call.
 * The sum is in double per texel; the block is rendered once per camera.
 * btf_sim_frame_views does the same from view blocks the caller holds (a
 * stored BTF read view by view: `btf simulate`), one code path for both so
 * a synthetic material and its stored copy give the same frames.
 */
#include "sim/sim.h"
#include "sim/sim-private.h"

#include <stdlib.h>
#include <string.h>

void btf_sim_frame_free(btf_sim_frame_t *f)
{
  if (!f) return;
  free(f->raw);
  free(f->sat);
  free(f->truth);
  free(f->radiance);
  free(f->variance);
  free(f->flags);
  memset(f, 0, sizeof *f);
}

static uint64_t cam_seed(uint64_t seed, int cam)
{
  uint64_t z = seed + 0x9e3779b97f4a7c15ULL * (uint64_t)(cam + 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/* Where camera c's view block comes from: rendered from a material into
 * scratch, or a stored BTF's block handed in by the caller. */
typedef struct view_src {
  btf_sim_material_t *m;
  const float *const *views;
} view_src_t;

static int get_view(const view_src_t *src, int rot, int c, float *scratch, const float **out)
{
  if (src->views) {
    *out = src->views[c];
    return *out ? 0 : BTF_EINVAL;
  }
  *out = scratch;
  return btf_sim_render_view(src->m, rot, c, scratch);
}

static int frame_impl(const view_src_t *src, const btf_rig_t *rig, int rot, int cam,
                      const float *drive, int n_exp, const double *exposures_s,
                      const btf_cam_model_t *cm, const btf_timing_t *tm, uint64_t seed,
                      int noise_free, btf_sim_frame_t *out, btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  int rc = btf_cam_check(cm, err);
  if (rc) return rc;
  if (tm && (rc = btf_timing_check(tm, err))) return rc;
  if (n_exp < 1 || n_exp > BTF_CAM_MAX_BRACKET)
    return btf_error_set(err, BTF_EINVAL, "sim frame: %d exposures (1..%d)", n_exp,
                         BTF_CAM_MAX_BRACKET);
  if (rot < 0 || rot >= rig->n_rot || cam >= rig->n_cam)
    return btf_error_set(err, BTF_ERANGE, "sim frame: rotation %d / camera %d out of range", rot,
                         cam);
  for (int l = 0; l < rig->n_led; l++)
    if (!(drive[l] >= 0 && drive[l] <= 1))
      return btf_error_set(err, BTF_EINVAL, "sim frame: drive[%d] = %g not in [0, 1]", l,
                           drive[l]);
  for (int k = 0; k < n_exp; k++) {
    if (!(exposures_s[k] > 0))
      return btf_error_set(err, BTF_EINVAL, "sim frame: exposure %d = %g s", k, exposures_s[k]);
    out->exposure_s[k] = exposures_s[k];
  }
  const int c0 = cam < 0 ? 0 : cam, nc = cam < 0 ? rig->n_cam : 1;
  const size_t n_tx = (size_t)btf_rig_n_tx(rig), per = (size_t)n_exp * n_tx;
  out->n_cam = nc;
  out->n_exp = n_exp;
  out->n_tx = n_tx;
  out->raw = malloc(nc * per * sizeof *out->raw);
  out->sat = malloc(nc * per);
  out->truth = malloc(nc * n_tx * sizeof(float));
  out->radiance = malloc(nc * n_tx * sizeof(float));
  out->variance = malloc(nc * n_tx * sizeof(float));
  out->flags = malloc(nc * n_tx);
  float *block = src->views ? NULL : btf_alloc((size_t)rig->n_led * n_tx * sizeof(float));
  double *acc = malloc(n_tx * sizeof(double));
  if (!out->raw || !out->sat || !out->truth || !out->radiance || !out->variance || !out->flags ||
      (!block && !src->views) || !acc) {
    rc = btf_error_set(err, BTF_ENOMEM, "sim frame: out of memory");
    goto fail;
  }
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(cm, &nz);
  for (int ci = 0; ci < nc; ci++) {
    int c = c0 + ci;
    const float *view;
    if ((rc = get_view(src, rot, c, block, &view))) {
      btf_error_set(err, rc, "sim frame: view (%d, %d): %s", rot, c, btf_strerror(rc));
      goto fail;
    }
    memset(acc, 0, n_tx * sizeof *acc);
    for (int l = 0; l < rig->n_led; l++) {
      if (drive[l] == 0) continue;
      const float *row = view + (size_t)l * n_tx;
      for (size_t j = 0; j < n_tx; j++) acc[j] += (double)drive[l] * row[j];
    }
    float *truth = out->truth + ci * n_tx;
    for (size_t j = 0; j < n_tx; j++) truth[j] = (float)acc[j];
    btf_sim_rng_t rng;
    btf_sim_rng_seed(&rng, cam_seed(seed, c));
    for (int k = 0; k < n_exp; k++) {
      rc = btf_cam_expose(cm, truth, n_tx, exposures_s[k], noise_free ? NULL : &rng,
                          out->raw + ci * per + k * n_tx, out->sat + ci * per + k * n_tx, err);
      if (rc) goto fail;
    }
    rc = btf_hdr_merge(&nz, n_exp, exposures_s, out->raw + ci * per, n_tx,
                       out->radiance + ci * n_tx, out->variance + ci * n_tx,
                       out->flags + ci * n_tx, err);
    if (rc) goto fail;
  }
  if (tm) {
    /* One step on a table already in place, after a different pattern. */
    double rdeg = 0, total;
    btf_timing_t t1 = *tm;
    t1.home_s = 0;
    btf_timing_step_t st = {0, 0, n_exp, exposures_s};
    if ((rc = btf_timing_schedule(&t1, &rdeg, 1, &st, 1, out->frame_start_s, &total, err)))
      goto fail;
    out->rig_time_s = total;
  }
  btf_free(block);
  free(acc);
  return 0;
fail:
  btf_free(block);
  free(acc);
  btf_sim_frame_free(out);
  return rc;
}

int btf_sim_frame(btf_sim_material_t *m, int rot, int cam, const float *drive, int n_exp,
                  const double *exposures_s, const btf_cam_model_t *cm,
                  const btf_timing_t *tm, uint64_t seed, int noise_free,
                  btf_sim_frame_t *out, btf_error_t *err)
{
  if (!m || !drive || !exposures_s || !cm || !out)
    return btf_error_set(err, BTF_EINVAL, "sim frame: missing argument");
  view_src_t src = {.m = m};
  return frame_impl(&src, &m->rig, rot, cam, drive, n_exp, exposures_s, cm, tm, seed,
                    noise_free, out, err);
}

int btf_sim_frame_views(const btf_rig_t *rig, const float *const *views, int rot, int cam,
                        const float *drive, int n_exp, const double *exposures_s,
                        const btf_cam_model_t *cm, const btf_timing_t *tm, uint64_t seed,
                        int noise_free, btf_sim_frame_t *out, btf_error_t *err)
{
  if (!rig || !views || !drive || !exposures_s || !cm || !out)
    return btf_error_set(err, BTF_EINVAL, "sim frame: missing argument");
  for (int c = cam < 0 ? 0 : cam; c < (cam < 0 ? rig->n_cam : cam + 1) && c < rig->n_cam; c++)
    if (!views[c])
      return btf_error_set(err, BTF_EINVAL, "sim frame: no view block for camera %d", c);
  view_src_t src = {.views = views};
  return frame_impl(&src, rig, rot, cam, drive, n_exp, exposures_s, cm, tm, seed, noise_free,
                    out, err);
}

uint64_t btf_sim_step_seed(uint64_t seed, int step)
{
  uint64_t z = seed + 0x9e3779b97f4a7c15ULL * ((uint64_t)step + 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
