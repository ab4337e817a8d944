/* test-frame-views.c — btf_sim_frame_views (a stored BTF's view blocks)
 * gives bit-identical frames to btf_sim_frame of the material the blocks
 * were rendered from, noisy and noise-free, all cameras and one; a missing
 * block is refused naming the camera. */
#include "sim/sim.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

static int same(const btf_sim_frame_t *a, const btf_sim_frame_t *b)
{
  size_t n = (size_t)a->n_cam * a->n_tx, r = n * a->n_exp;
  return a->n_cam == b->n_cam && a->n_exp == b->n_exp && a->n_tx == b->n_tx &&
         !memcmp(a->raw, b->raw, r * 2) && !memcmp(a->truth, b->truth, n * 4) &&
         !memcmp(a->radiance, b->radiance, n * 4) && !memcmp(a->flags, b->flags, n) &&
         a->rig_time_s == b->rig_time_s;
}

int main(void)
{
  btf_rig_t rig;
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&rig, "tiny", NULL) == 0);
  btf_sim_material_t *m = NULL;
  CHECK_MSG(btf_sim_material_new(&rig, "fabric", 3, &m, &err) == 0, "%s", err.msg);
  if (!m) return check_result("frame-views");
  int n_tx = btf_rig_n_tx(&rig), rot = 2;
  float *blocks[8] = {0};
  for (int c = 0; c < rig.n_cam; c++) {
    blocks[c] = btf_alloc(sizeof(float) * rig.n_led * n_tx);
    CHECK(btf_sim_render_view(m, rot, c, blocks[c]) == 0);
  }
  float drive[64] = {0};
  for (int l = 0; l < rig.n_led; l += 3) drive[l] = 1;
  double ex[2] = {0.002, 0.03};
  btf_cam_model_t cm = btf_cam_model_default();
  btf_timing_t tm = btf_timing_default();
  for (int nf = 0; nf < 2; nf++)
    for (int cam = -1; cam < 2; cam += 2) {
      btf_sim_frame_t a, b;
      CHECK(btf_sim_frame(m, rot, cam, drive, 2, ex, &cm, &tm, 99, nf, &a, &err) == 0);
      CHECK_MSG(btf_sim_frame_views(&rig, (const float *const *)blocks, rot, cam, drive, 2, ex,
                                    &cm, &tm, 99, nf, &b, &err) == 0, "%s", err.msg);
      CHECK_MSG(same(&a, &b), "noise_free %d cam %d differ", nf, cam);
      btf_sim_frame_free(&a);
      btf_sim_frame_free(&b);
    }
  btf_sim_frame_t f;
  float *save = blocks[1];
  blocks[1] = NULL;
  CHECK(btf_sim_frame_views(&rig, (const float *const *)blocks, rot, -1, drive, 2, ex, &cm, &tm,
                            1, 0, &f, &err) == BTF_EINVAL && strstr(err.msg, "camera 1"));
  blocks[1] = save;
  for (int c = 0; c < rig.n_cam; c++) btf_free(blocks[c]);
  btf_sim_material_free(m);
  btf_rig_free(&rig);
  return check_result("frame-views");
}
