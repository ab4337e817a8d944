/* material.c — material classes, parameter draws, relief and attribute maps.
 *
 * Model: each class draws its parameters from ranges chosen to match real
 * materials (sim/README.md lists them) with xoshiro256** seeded from
 * (class, seed); the relief's random lattice (Worley feature points, pores,
 * noise values) is a stateless hash of (seed, lattice index), so the
 * material is a pure function of (rig size, params). All lattices wrap with
 * the texel grid, so the relief tiles and border texels have neighbours.
 *
 * Lengths are texel widths; heights too (a depth of 0.5 is half a texel).
 */
#include "sim/sim-private.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static const char *const class_names[] = {"leather", "fabric", "metal", "broad"};
enum { N_CLASSES = 4 };

int btf_sim_class_count(void) { return N_CLASSES; }

const char *btf_sim_class_name(int i)
{
  return i >= 0 && i < N_CLASSES ? class_names[i] : NULL;
}

static int class_index(const char *cls)
{
  for (int i = 0; cls && i < N_CLASSES; i++)
    if (!strcmp(cls, class_names[i])) return i;
  return -1;
}

int btf_sim_class_default_count(const char *cls)
{
  int i = class_index(cls);
  /* broad spans more than one class: as many as leather. 23 of them
   * projected the outside samples no better than 12 did (`small`, within
   * 3%), at 5x the log basis's training time. */
  return i < 0 ? 0 : i == 0 || i == 3 ? 12 : 8;
}

uint64_t btf_sim__fnv(const char *s) { return btf_fnv1a(BTF_FNV1A_BASIS, s, strlen(s)); }

uint64_t btf_sim_sample_seed(const char *cls, uint64_t db_seed, int k)
{
  /* Only the class's own name enters, never its index: a new class leaves
   * every other class's samples as they were. */
  return btf_sim__mix(btf_sim__mix(db_seed ^ btf_sim__fnv(cls)) + (uint64_t)k);
}

void btf_sim__xoshiro_seed(uint64_t s[4], uint64_t seed)
{
  uint64_t x = seed;
  for (int i = 0; i < 4; i++) s[i] = btf_sim__splitmix(&x);
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

double btf_sim__xoshiro_u01(uint64_t s[4])
{
  uint64_t out = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = rotl(s[3], 45);
  return (out >> 11) * 0x1.0p-53;
}

/* ---- colour: hue (deg), saturation, value -> linear RGB, max channel = value */
static void hsv_rgb(double hue_deg, double sat, double val, double rgb[3])
{
  double h = fmod(fmod(hue_deg, 360) + 360, 360) / 60;
  double c[3];
  int i = (int)h;
  double f = h - i;
  double p = 0, q = 1 - f, t = f;
  switch (i) {
  case 0: c[0] = 1; c[1] = t; c[2] = p; break;
  case 1: c[0] = q; c[1] = 1; c[2] = p; break;
  case 2: c[0] = p; c[1] = 1; c[2] = t; break;
  case 3: c[0] = p; c[1] = q; c[2] = 1; break;
  case 4: c[0] = t; c[1] = p; c[2] = 1; break;
  default: c[0] = 1; c[1] = p; c[2] = q; break;
  }
  for (int k = 0; k < 3; k++) rgb[k] = val * (1 - sat * (1 - c[k]));
}

/* Leather dyes, as real finished hides come: hue, saturation and value
 * (linear albedo of the brightest channel) ranges, and a draw weight. */
static const struct dye {
  const char *name;
  double hue, s0, s1, v0, v1, w;
} leather_dyes[] = {
  {"natural", 32, 0.45, 0.65, 0.30, 0.50, 2},
  {"cognac", 24, 0.55, 0.80, 0.12, 0.28, 2},
  {"dark-brown", 20, 0.40, 0.70, 0.04, 0.10, 2},
  {"black", 30, 0.10, 0.30, 0.025, 0.05, 1.5},
  {"oxblood", 355, 0.60, 0.85, 0.06, 0.14, 1},
  {"navy", 220, 0.40, 0.70, 0.04, 0.10, 1},
  {"olive", 80, 0.30, 0.55, 0.06, 0.14, 0.7},
  {"red", 5, 0.70, 0.90, 0.14, 0.28, 0.7},
  {"cream", 40, 0.12, 0.25, 0.50, 0.70, 0.8},
};

/* Measured F0 of polished metals (linear RGB), as tabulated for PBR. */
static const struct metal {
  const char *name;
  double f0[3];
} metals[] = {
  {"aluminium", {0.913, 0.922, 0.924}}, {"steel", {0.560, 0.570, 0.580}},
  {"gold", {1.000, 0.766, 0.336}},      {"copper", {0.955, 0.638, 0.538}},
  {"brass", {0.910, 0.778, 0.423}},     {"titanium", {0.542, 0.497, 0.449}},
};

static double fresnel_f0(double n) { return (n - 1) * (n - 1) / ((n + 1) * (n + 1)); }

static void draw_leather(btf_sim__rng_t *r, btf_sim_params_t *p)
{
  p->relief = BTF_SIM_RELIEF_LEATHER;
  double wsum = 0;
  for (size_t i = 0; i < sizeof leather_dyes / sizeof *leather_dyes; i++) wsum += leather_dyes[i].w;
  double x = btf_sim__rng_u01(r) * wsum;
  const struct dye *d = leather_dyes;
  for (size_t i = 0; i < sizeof leather_dyes / sizeof *leather_dyes; i++) {
    d = &leather_dyes[i];
    if ((x -= d->w) < 0) break;
  }
  double hue = d->hue + btf_sim__rng_uni(r, -6, 6);
  double sat = btf_sim__rng_uni(r, d->s0, d->s1), val = btf_sim__rng_uni(r, d->v0, d->v1);
  hsv_rgb(hue, sat, val, p->albedo_rgb);
  /* Dye pools in the creases: same hue, deeper. */
  hsv_rgb(hue, fmin(1, sat * 1.15), val * 0.6, p->albedo2_rgb);
  p->feature_texel = btf_sim__rng_uni(r, 2.5, 5.0);
  /* Grain depth over cell width: embossed and milled finished leathers
   * (upholstery, automotive, shoe uppers) have 0.05-0.1 mm grain on
   * 1-2 mm cells. An earlier 0.08-0.18 gave steep-walled creases whose
   * shadows made the rank-32 log residual of single samples reach 0.39. */
  p->depth_texel = p->feature_texel * btf_sim__rng_uni(r, 0.045, 0.10);
  p->crease_frac = btf_sim__rng_uni(r, 0.12, 0.25);
  p->fine_depth_texel = p->depth_texel * btf_sim__rng_uni(r, 0.10, 0.30);
  p->pore_density = btf_sim__rng_uni(r, 0.02, 0.12);
  /* Follicle pores are 50-150 um across, a fraction of a 0.3-0.4 mm texel.
   * Wells of 0.5-1 texel with depth up to 0.9 (as first drawn) made each
   * pore texel a shape of its own: in a held-out leather four such texels
   * carried 90% of the projection's log error. */
  p->pore_radius_texel = btf_sim__rng_uni(r, 0.12, 0.30);
  p->pore_depth_texel = btf_sim__rng_uni(r, 0.15, 0.45);
  p->albedo_var = btf_sim__rng_uni(r, 0.05, 0.20);
  p->cavity_dark = btf_sim__rng_uni(r, 0.40, 0.80);
  double f0 = fresnel_f0(btf_sim__rng_uni(r, 1.45, 1.60));
  for (int k = 0; k < 3; k++) p->f0_rgb[k] = f0;
  /* Finish: glossy (top-coated), semi-aniline, or matte. */
  double fin = btf_sim__rng_u01(r);
  double a = fin < 0.35 ? btf_sim__rng_uni(r, 0.17, 0.28)
           : fin < 0.75 ? btf_sim__rng_uni(r, 0.28, 0.42)
                        : btf_sim__rng_uni(r, 0.42, 0.58);
  p->alpha_u = p->alpha_v = a;
  p->alpha_var = btf_sim__rng_uni(r, 0.08, 0.25);
  p->alpha_cavity = btf_sim__rng_uni(r, 1.15, 1.6);
  p->spec_weight = 1;
  p->on_sigma_deg = btf_sim__rng_uni(r, 10, 25);
  p->penumbra_deg = btf_sim__rng_uni(r, 2.5, 6);
  p->interrefl = btf_sim__rng_uni(r, 0.6, 1.0);
  p->floor_irr = btf_sim__rng_uni(r, 2e-5, 8e-5);
}

static void draw_fabric(btf_sim__rng_t *r, btf_sim_params_t *p)
{
  p->relief = BTF_SIM_RELIEF_WEAVE;
  p->variant = btf_sim__rng_u01(r) < 0.6 ? 0 : 1;
  p->feature_texel = btf_sim__rng_uni(r, 1.6, 3.2);     /* thread pitch */
  p->crease_frac = btf_sim__rng_uni(r, 0.60, 0.88);     /* thread width / pitch */
  p->depth_texel = p->feature_texel * btf_sim__rng_uni(r, 0.25, 0.40);
  p->fine_depth_texel = p->depth_texel * btf_sim__rng_uni(r, 0.05, 0.15);
  double hue = btf_sim__rng_uni(r, 0, 360), sat = btf_sim__rng_uni(r, 0.15, 0.8);
  double val = exp(btf_sim__rng_uni(r, log(0.06), log(0.7)));
  hsv_rgb(hue, sat, val, p->albedo_rgb);
  if (btf_sim__rng_u01(r) < 0.6)
    hsv_rgb(hue + btf_sim__rng_uni(r, -8, 8), sat, val * btf_sim__rng_uni(r, 0.85, 1.0), p->albedo2_rgb);
  else
    hsv_rgb(btf_sim__rng_uni(r, 0, 360), btf_sim__rng_uni(r, 0.1, 0.8),
            exp(btf_sim__rng_uni(r, log(0.06), log(0.7))), p->albedo2_rgb);
  p->albedo_var = btf_sim__rng_uni(r, 0.04, 0.12);
  p->cavity_dark = btf_sim__rng_uni(r, 0.3, 0.6);
  double f0 = fresnel_f0(btf_sim__rng_uni(r, 1.45, 1.58));
  for (int k = 0; k < 3; k++) p->f0_rgb[k] = f0;
  /* Fibres are cylinders along the thread: slopes vary across them, so the
   * lobe is narrow along the fibre and wide across it. */
  p->alpha_u = btf_sim__rng_uni(r, 0.25, 0.40);
  p->alpha_v = btf_sim__rng_uni(r, 0.50, 0.65);
  p->alpha_var = btf_sim__rng_uni(r, 0.05, 0.15);
  p->alpha_cavity = 1.1;
  p->spec_weight = 1;
  p->on_sigma_deg = btf_sim__rng_uni(r, 20, 35);
  p->penumbra_deg = btf_sim__rng_uni(r, 3.5, 7);
  p->interrefl = btf_sim__rng_uni(r, 0.7, 1.0);
  p->floor_irr = btf_sim__rng_uni(r, 2e-5, 8e-5);
}

static void draw_metal(btf_sim__rng_t *r, btf_sim_params_t *p)
{
  const struct metal *mt = &metals[(int)(btf_sim__rng_u01(r) * (sizeof metals / sizeof *metals))];
  double jit = btf_sim__rng_uni(r, 0.96, 1.0);
  for (int k = 0; k < 3; k++) p->f0_rgb[k] = mt->f0[k] * jit;
  /* Oxide and dirt in the grooves: a weak diffuse of the metal's tint. */
  double dv = btf_sim__rng_uni(r, 0.02, 0.06);
  for (int k = 0; k < 3; k++) {
    p->albedo_rgb[k] = dv * (0.5 + 0.5 * p->f0_rgb[k]);
    p->albedo2_rgb[k] = dv * 0.5;
  }
  p->albedo_var = btf_sim__rng_uni(r, 0.1, 0.3);
  p->cavity_dark = btf_sim__rng_uni(r, 0.5, 0.8);
  p->spec_weight = 1;
  p->on_sigma_deg = 10;
  p->penumbra_deg = btf_sim__rng_uni(r, 1.5, 4);
  p->interrefl = btf_sim__rng_uni(r, 0.5, 0.9);
  p->floor_irr = btf_sim__rng_uni(r, 2e-5, 8e-5);
  /* Hand-hammered sheet, either polished (isotropic lobe) or brushed
   * after hammering (streaks and an anisotropic lobe on top of the dents).
   * Bare brushed sheet without dents is left out: it casts no shadows, so
   * its BTF is an SVBRDF. */
  p->feature_texel = btf_sim__rng_uni(r, 2.0, 4.0);
  p->depth_texel = p->feature_texel * btf_sim__rng_uni(r, 0.10, 0.20);
  if (btf_sim__rng_u01(r) < 0.5) {
    p->relief = BTF_SIM_RELIEF_BRUSHED;
    static const int dirs[][2] = {{1, 0}, {0, 1}, {1, 1}, {2, 1}, {1, 2}, {1, -1}};
    int di = (int)(btf_sim__rng_u01(r) * 6);
    p->dir_a = dirs[di][0];
    p->dir_b = dirs[di][1];
    p->pore_radius_texel = btf_sim__rng_uni(r, 0.5, 1.0);  /* streak spacing */
    p->fine_depth_texel = btf_sim__rng_uni(r, 0.02, 0.05);  /* streak depth */
    p->alpha_u = btf_sim__rng_uni(r, 0.08, 0.14);
    p->alpha_v = btf_sim__rng_uni(r, 0.18, 0.30);
  } else {
    p->relief = BTF_SIM_RELIEF_HAMMERED;
    p->fine_depth_texel = btf_sim__rng_uni(r, 0.005, 0.02);
    p->alpha_u = p->alpha_v = btf_sim__rng_uni(r, 0.12, 0.25);
  }
  p->alpha_var = btf_sim__rng_uni(r, 0.1, 0.3);
  p->alpha_cavity = btf_sim__rng_uni(r, 1.2, 1.8);
}

static double rng_loguni(btf_sim__rng_t *r, double a, double b)
{
  return a * pow(b / a, btf_sim__rng_u01(r));
}

/* The broad class: what a lab will meet beyond finished leather (issue 18,
 * item 7). Grain and dent reliefs up to steep walls with hard shadows,
 * any dye from near black to pale, gloss from matte to sharp (GGX alpha
 * 0.05-0.6) and coats up to F0 0.5, stray light down to 1e-6 of an LED:
 * entries over 6 to 9 decades at `small`. Log-uniform where a range spans a decade
 * or more, so its low end is drawn as often as its high one. */
static void draw_broad(btf_sim__rng_t *r, btf_sim_params_t *p)
{
  const int dents = btf_sim__rng_u01(r) < 0.3;
  p->relief = dents ? BTF_SIM_RELIEF_HAMMERED : BTF_SIM_RELIEF_LEATHER;
  p->feature_texel = btf_sim__rng_uni(r, 2.0, 6.0);
  /* 0.04 (finished leather) to 0.35 of the cell: walls steep enough for
   * cast shadows several texels long under the low ring */
  p->depth_texel = p->feature_texel * rng_loguni(r, 0.04, 0.35);
  p->crease_frac = btf_sim__rng_uni(r, 0.10, 0.35);
  p->fine_depth_texel = p->depth_texel * btf_sim__rng_uni(r, dents ? 0.02 : 0.10, 0.30);
  p->pore_density = dents ? 0 : btf_sim__rng_uni(r, 0, 0.12);
  p->pore_radius_texel = btf_sim__rng_uni(r, 0.12, 0.30);
  p->pore_depth_texel = btf_sim__rng_uni(r, 0.15, 0.45);
  double hue = btf_sim__rng_uni(r, 0, 360), sat = btf_sim__rng_uni(r, 0, 0.85);
  double val = rng_loguni(r, 0.01, 0.85);
  hsv_rgb(hue, sat, val, p->albedo_rgb);
  hsv_rgb(hue, fmin(1, sat * 1.15), val * btf_sim__rng_uni(r, 0.4, 0.9), p->albedo2_rgb);
  p->albedo_var = btf_sim__rng_uni(r, 0, 0.25);
  p->cavity_dark = btf_sim__rng_uni(r, 0.3, 1.0);
  /* three in four are plain dielectrics; the rest carry a strong clear
   * coat or lacquer, up to half the light reflected at normal incidence */
  double f0 = btf_sim__rng_u01(r) < 0.75 ? fresnel_f0(btf_sim__rng_uni(r, 1.40, 1.80))
                                         : rng_loguni(r, 0.08, 0.5);
  for (int k = 0; k < 3; k++) p->f0_rgb[k] = f0;
  p->alpha_u = p->alpha_v = rng_loguni(r, 0.05, 0.6);
  p->alpha_var = btf_sim__rng_uni(r, 0.05, 0.25);
  p->alpha_cavity = btf_sim__rng_uni(r, 1.0, 1.6);
  p->spec_weight = 1;
  p->on_sigma_deg = btf_sim__rng_uni(r, 0, 30);
  p->penumbra_deg = rng_loguni(r, 0.3, 6);
  p->interrefl = btf_sim__rng_uni(r, 0.3, 1.0);
  p->floor_irr = rng_loguni(r, 1e-6, 8e-5);
}

int btf_sim_params_draw(const char *cls, uint64_t seed, btf_sim_params_t *p,
                        btf_error_t *err)
{
  int ci = class_index(cls);
  if (ci < 0)
    return btf_error_set(err, BTF_ENOTFOUND,
                         "unknown material class '%s' (known: leather, fabric, metal, broad)",
                         cls ? cls : "(null)");
  memset(p, 0, sizeof *p);
  snprintf(p->cls, sizeof p->cls, "%s", cls);
  p->seed = seed;
  btf_sim__rng_t r;
  btf_sim__rng_seed(&r, btf_sim__mix(seed) ^ btf_sim__fnv(cls));
  switch (ci) {
  case 0: draw_leather(&r, p); break;
  case 1: draw_fabric(&r, p); break;
  case 2: draw_metal(&r, p); break;
  default: draw_broad(&r, p); break;
  }
  return 0;
}

/* ---- periodic noise ------------------------------------------------------ */
static inline int wrapi(int64_t i, int n) { int64_t r = i % n; return (int)(r < 0 ? r + n : r); }
static inline double fade(double t) { return t * t * t * (t * (t * 6 - 15) + 10); }

/* Value noise in [-1, 1]; (x, y) in lattice cells, period nx x ny cells. */
static double vnoise(uint64_t seed, uint64_t stream, double x, double y, int nx, int ny)
{
  double fx = floor(x), fy = floor(y);
  int i = (int)fx, j = (int)fy;
  double tx = fade(x - fx), ty = fade(y - fy);
  double v[4];
  for (int k = 0; k < 4; k++)
    v[k] = 2 * btf_sim__hash01(seed, wrapi(i + (k & 1), nx), wrapi(j + (k >> 1), ny), stream) - 1;
  return (v[0] * (1 - tx) + v[1] * tx) * (1 - ty) + (v[2] * (1 - tx) + v[3] * tx) * ty;
}

/* Two octaves over the texel field (u, w in texels), base cell `cell` texels. */
static double fbm(uint64_t seed, uint64_t stream, double u, double w, int W, int H, double cell)
{
  int nx = (int)fmax(1, lround(W / cell)), ny = (int)fmax(1, lround(H / cell));
  double a = vnoise(seed, stream, u / W * nx, w / H * ny, nx, ny);
  double b = vnoise(seed, stream + 1, u / W * nx * 2, w / H * ny * 2, nx * 2, ny * 2);
  return (a + 0.5 * b) / 1.5;
}

/* Periodic Worley distances F1 <= F2 (texels) over nx x ny jittered cells;
 * *cell gets the nearest cell's id. The 5x5 neighbourhood makes F2 exact
 * for jitter in [0.1, 0.9]. */
static void worley(uint64_t seed, uint64_t stream, double u, double w, int W, int H,
                   int nx, int ny, double *f1, double *f2, int *cell)
{
  double cx = (double)W / nx, cy = (double)H / ny;
  int ci = (int)floor(u / cx), cj = (int)floor(w / cy);
  double d1 = 1e30, d2 = 1e30;
  int best = 0;
  for (int dj = -2; dj <= 2; dj++)
    for (int di = -2; di <= 2; di++) {
      int i = ci + di, j = cj + dj, wi = wrapi(i, nx), wj = wrapi(j, ny);
      double px = (i + 0.1 + 0.8 * btf_sim__hash01(seed, wi, wj, stream)) * cx;
      double py = (j + 0.1 + 0.8 * btf_sim__hash01(seed, wi, wj, stream + 7)) * cy;
      double d = hypot(u - px, w - py);
      if (d < d1) {
        d2 = d1;
        d1 = d;
        best = wj * nx + wi;
      } else if (d < d2) {
        d2 = d;
      }
    }
  *f1 = d1;
  *f2 = d2;
  if (cell) *cell = best;
}

/* ---- relief -------------------------------------------------------------
 * Each builder fills height[pt] and, per point, the tangent direction in the
 * plane (tx, ty), the weft/second-colour weight mix2 and a brightness factor
 * var (per cell or per thread). */
typedef struct aux { float tx, ty, mix2, var; } aux_t;  /* mix2 < 0: backing */
#define BACKING_ALBEDO 0.015  /* black flock on the sample holder */

static void relief_leather(btf_sim_material_t *m, aux_t *ax)
{
  const btf_sim_params_t *p = &m->p;
  int W = m->rig.width, H = m->rig.height, ss = m->ss;
  int nx = (int)fmax(2, lround(W / p->feature_texel)), ny = (int)fmax(2, lround(H / p->feature_texel));
  double fine_cell = p->feature_texel / 2.7;
  int nx2 = (int)fmax(3, lround(W / fine_cell)), ny2 = (int)fmax(3, lround(H / fine_cell));
  double cw = p->crease_frac * p->feature_texel, cw2 = p->crease_frac * fine_cell;
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      double u = (X + 0.5) / ss, w = (Y + 0.5) / ss, f1, f2, g1, g2;
      int cell;
      worley(p->seed, 1, u, w, W, H, nx, ny, &f1, &f2, &cell);
      double g = (f2 - f1) / cw, dome = fmin(1, pow(f1 / (0.5 * p->feature_texel), 2));
      double grain = (1 - exp(-g * g)) * (1 - 0.3 * dome);
      worley(p->seed, 11, u, w, W, H, nx2, ny2, &g1, &g2, NULL);
      double gg = (g2 - g1) / cw2;
      double fine = 1 - exp(-gg * gg);
      m->height[pt] = (float)(p->depth_texel * grain + p->fine_depth_texel * fine);
      ax[pt] = (aux_t){1, 0, 0,
                       (float)(1 + p->albedo_var * (btf_sim__hash01(p->seed, cell, 0, 21) - 0.5))};
    }
  /* Pores: Gaussian pits, splatted over their own window. */
  btf_sim__rng_t r;
  btf_sim__rng_seed(&r, btf_sim__mix(p->seed ^ 0x706f726573ULL));
  int n_pore = (int)lround(p->pore_density * W * H);
  int rad = (int)ceil(3 * p->pore_radius_texel * ss);
  for (int k = 0; k < n_pore; k++) {
    double pu = btf_sim__rng_u01(&r) * W, pw = btf_sim__rng_u01(&r) * H;
    double rr = p->pore_radius_texel * btf_sim__rng_uni(&r, 0.7, 1.3);
    double dd = p->pore_depth_texel * btf_sim__rng_uni(&r, 0.6, 1.2);
    int X0 = (int)floor(pu * ss), Y0 = (int)floor(pw * ss);
    for (int dy = -rad; dy <= rad; dy++)
      for (int dx = -rad; dx <= rad; dx++) {
        double u = (X0 + dx + 0.5) / ss - pu, w = (Y0 + dy + 0.5) / ss - pw;
        double e = (u * u + w * w) / (rr * rr);
        if (e > 9) continue;
        m->height[wrapi(Y0 + dy, m->hh) * m->hw + wrapi(X0 + dx, m->hw)] -= (float)(dd * exp(-e));
      }
  }
}

/* Over/under centre line of a thread at crossing coordinate t (crossing
 * centres at integers): plain weave alternates every crossing, 2/2 twill
 * every two. Both are +1/-1 at crossing centres. */
static double weave_s(int variant, double t)
{
  if (variant == 0) return cos(M_PI * t);
  return fmax(-1, fmin(1, M_SQRT2 * cos(M_PI / 2 * (t - 0.5))));
}

static void relief_weave(btf_sim_material_t *m, aux_t *ax)
{
  const btf_sim_params_t *p = &m->p;
  int W = m->rig.width, H = m->rig.height, ss = m->ss;
  int per = p->variant == 0 ? 2 : 4;
  int nx = (int)fmax(per, per * lround(W / p->feature_texel / per));
  int ny = (int)fmax(per, per * lround(H / p->feature_texel / per));
  double px = (double)W / nx, py = (double)H / ny, A = p->depth_texel / 2;
  /* Fibres run along the striations below, which wind round the yarn at
   * psi = atan(crease_frac px / (6 py)) to its axis (5.7-8.4 deg, a
   * low-twist yarn); the tangent, later projected on the tangent plane,
   * then also follows the yarn's rise and fall over the crossings. */
  double psi_warp = atan(p->crease_frac * px / (6 * py)), psi_weft = atan(p->crease_frac * py / (6 * px));
  float warp_tx = (float)-sin(psi_warp), warp_ty = (float)cos(psi_warp);
  float weft_tx = (float)cos(psi_weft), weft_ty = (float)-sin(psi_weft);
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      double u = (X + 0.5) / ss, w = (Y + 0.5) / ss;
      int i = (int)floor(u / px), j = (int)floor(w / py);
      /* Warp thread i runs along y, weft thread j along x. */
      double dx = (u - (i + 0.5) * px) / (0.5 * p->crease_frac * px);
      double dy = (w - (j + 0.5) * py) / (0.5 * p->crease_frac * py);
      double hwarp = -1e9, hweft = -1e9;
      if (fabs(dx) < 1) {
        double stria = cos(2 * M_PI * (1.5 * dx + 0.5 * w / py));
        hwarp = A * weave_s(p->variant, w / py - 0.5 + i) + 0.9 * A * sqrt(1 - dx * dx) +
                p->fine_depth_texel * stria * sqrt(1 - dx * dx);
      }
      if (fabs(dy) < 1) {
        double stria = cos(2 * M_PI * (1.5 * dy + 0.5 * u / px));
        hweft = -A * weave_s(p->variant, u / px - 0.5 + j) + 0.9 * A * sqrt(1 - dy * dy) +
                p->fine_depth_texel * stria * sqrt(1 - dy * dy);
      }
      double floor_h = -3 * A;  /* the holder under the whole cloth */
      if (hwarp >= hweft && hwarp > floor_h) {
        m->height[pt] = (float)hwarp;
        ax[pt] = (aux_t){warp_tx, warp_ty, 0, (float)(1 + p->albedo_var * (btf_sim__hash01(p->seed, wrapi(i, nx), 0, 31) - 0.5))};
      } else if (hweft > floor_h) {
        m->height[pt] = (float)hweft;
        ax[pt] = (aux_t){weft_tx, weft_ty, 1, (float)(1 + p->albedo_var * (btf_sim__hash01(p->seed, wrapi(j, ny), 1, 31) - 0.5))};
      } else {
        /* A gap: the dark holder the cloth is mounted on shows through. */
        m->height[pt] = (float)floor_h;
        ax[pt] = (aux_t){1, 0, -1, 1};
      }
    }
}

static void relief_hammered(btf_sim_material_t *m, aux_t *ax)
{
  const btf_sim_params_t *p = &m->p;
  int W = m->rig.width, H = m->rig.height, ss = m->ss;
  int nx = (int)fmax(2, lround(W / p->feature_texel)), ny = (int)fmax(2, lround(H / p->feature_texel));
  double rc = 0.7 * p->feature_texel;
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      double u = (X + 0.5) / ss, w = (Y + 0.5) / ss, f1, f2;
      worley(p->seed, 41, u, w, W, H, nx, ny, &f1, &f2, NULL);
      double dent = fmin(1, (f1 / rc) * (f1 / rc));
      m->height[pt] = (float)(p->depth_texel * (dent - 1) +
                              p->fine_depth_texel * fbm(p->seed, 43, u, w, W, H, 0.7));
      ax[pt] = (aux_t){1, 0, (float)fmax(0, fbm(p->seed, 45, u, w, W, H, 3.0)), 1};
    }
}

static int gcd(int a, int b) { while (b) { int t = a % b; a = b; b = t; } return a < 0 ? -a : a; }

/* Streaks are periodic 1D noise across the brushing direction (a, b); the
 * lattice index wraps with period q so the field tiles: u -> u + W moves
 * the phase by b*(W/L)*q, a multiple of q. */
static void relief_brushed(btf_sim_material_t *m, aux_t *ax)
{
  const btf_sim_params_t *p = &m->p;
  int W = m->rig.width, H = m->rig.height, ss = m->ss, L = gcd(W, H);
  relief_hammered(m, ax);  /* the dents first, streaks on top */
  double len = hypot(p->dir_a, p->dir_b);
  double spacing = fmax(p->pore_radius_texel, 2.0 / ss);
  int q = (int)fmax(2, floor(L * len / spacing));
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      double u = (X + 0.5) / ss, w = (Y + 0.5) / ss;
      double s = (-p->dir_b * u + p->dir_a * w) / L * q;   /* across, in streaks */
      double h = 0, amp = 1;
      for (int o = 0, qq = q; o < 3; o++, qq *= 2, amp *= 0.5) {
        double x = s * (1 << o), fx = floor(x), t = fade(x - fx);
        int64_t i = (int64_t)fx;
        double v0 = btf_sim__hash01(p->seed, wrapi(i, qq), o, 51);
        double v1 = btf_sim__hash01(p->seed, wrapi(i + 1, qq), o, 51);
        h += amp * (2 * (v0 + (v1 - v0) * t) - 1);
      }
      double along = 1 + 0.5 * fbm(p->seed, 53, u, w, W, H, 4.0);
      m->height[pt] += (float)(p->fine_depth_texel * h / 1.75 * along);
      ax[pt].tx = (float)(p->dir_a / len);
      ax[pt].ty = (float)(p->dir_b / len);
    }
}

static void relief_simple(btf_sim_material_t *m, aux_t *ax)
{
  const btf_sim_params_t *p = &m->p;
  int W = m->rig.width, H = m->rig.height, ss = m->ss;
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      double h = 0;
      if (p->relief == BTF_SIM_RELIEF_PIT) {
        double u = (X + 0.5) / ss - (W / 2 + 0.5), w = (Y + 0.5) / ss - (H / 2 + 0.5);
        double r = hypot(u, w), e = (r - p->feature_texel + 0.05) / 0.1;
        double step = e <= 0 ? 0 : e >= 1 ? 1 : e * e * (3 - 2 * e);
        h = -p->depth_texel * (1 - step);
      }
      m->height[pt] = (float)h;
      ax[pt] = (aux_t){1, 0, 0, 1};
    }
}

/* ---- maps ---------------------------------------------------------------- */
float btf_sim__height_at(const btf_sim_material_t *m, double x, double y)
{
  double fx = floor(x), fy = floor(y);
  int i = (int)fx, j = (int)fy;
  float tx = (float)(x - fx), ty = (float)(y - fy);
  int i0 = wrapi(i, m->hw), i1 = i0 + 1 == m->hw ? 0 : i0 + 1;
  int j0 = wrapi(j, m->hh), j1 = j0 + 1 == m->hh ? 0 : j0 + 1;
  const float *h = m->height;
  float a = h[j0 * m->hw + i0] + (h[j0 * m->hw + i1] - h[j0 * m->hw + i0]) * tx;
  float b = h[j1 * m->hw + i0] + (h[j1 * m->hw + i1] - h[j1 * m->hw + i0]) * tx;
  return a + (b - a) * ty;
}

/* Horizon of grid point pt toward azimuth bin az: the largest tangent
 * (h - h0) / dist over the march. The soft shadow toward a light of
 * elevation tangent `slope` is then a function of slope - horizon alone
 * (see btf_sim__soft_vis), which is why shadows cost one horizon map per
 * material instead of one march per (rotation, LED, point). Values below
 * h_floor cannot change any rig light's visibility, so the march stops when
 * nothing further can raise the horizon above max(horizon, h_floor). */
static float march_horizon(const btf_sim_material_t *m, int pt, int az, double h_floor)
{
  double ph = 2 * M_PI * az / m->n_az;
  double ux = cos(ph) * m->ss, uy = sin(ph) * m->ss;
  double X = pt % m->hw, Y = pt / m->hw, h0 = m->height[pt] + 1e-4;
  double dist = 0.5 / m->ss, max_dist = fmax(m->rig.width, m->rig.height), hz = -1e9;
  while (dist < max_dist) {
    if ((m->h_max - h0) / dist <= fmax(hz, h_floor)) break;
    double t = (btf_sim__height_at(m, X + ux * dist, Y + uy * dist) - h0) / dist;
    if (t > hz) hz = t;
    dist += fmax(0.5 / m->ss, 0.08 * dist);
  }
  return (float)fmax(hz, h_floor - 1);
}

/* Soft visibility in [0, 1] of direction d (unit, d[2] > 0) from point pt:
 * the light is a disk of half-width penumbra_deg; it is half hidden when
 * its centre sits on the horizon and fully hidden tan(penumbra) below it.
 * Linear in azimuth between horizon bins, smoothstepped. */
float btf_sim__vis(const btf_sim_material_t *m, int pt, const double d[3])
{
  double st = hypot(d[0], d[1]);
  if (st < 1e-9) return 1;
  double a = atan2(d[1], d[0]) / (2 * M_PI) * m->n_az;
  if (a < 0) a += m->n_az;
  int a0 = (int)a, a1;
  if (a0 >= m->n_az) a0 = 0;
  a1 = a0 + 1 == m->n_az ? 0 : a0 + 1;
  double f = a - floor(a);
  const float *hz = m->horizon;
  double h0 = hz[(size_t)a0 * m->n_pt + pt], h = h0 + (hz[(size_t)a1 * m->n_pt + pt] - h0) * f;
  double v = 0.5 + 0.5 * (d[2] / st - h) / m->tan_penumbra;
  v = v < 0 ? 0 : v > 1 ? 1 : v;
  return (float)(v * v * (3 - 2 * v));
}

int btf_sim__build_maps(btf_sim_material_t *m, btf_error_t *err)
{
  const btf_sim_params_t *p = &m->p;
  int n = m->n_pt;
  aux_t *ax = malloc((size_t)n * sizeof *ax);
  m->height = malloc((size_t)n * sizeof(float));
  m->nrm = malloc((size_t)n * 3 * sizeof(float));
  m->tng = malloc((size_t)n * 3 * sizeof(float));
  m->alb = malloc((size_t)n * 3 * sizeof(float));
  m->f0 = malloc((size_t)n * 3 * sizeof(float));
  m->au = malloc((size_t)n * sizeof(float));
  m->av = malloc((size_t)n * sizeof(float));
  m->vis = malloc((size_t)n * sizeof(float));
  if (p->relief == BTF_SIM_RELIEF_WEAVE) m->fib = malloc((size_t)n * sizeof(float));
  if (!ax || !m->height || !m->nrm || !m->tng || !m->alb || !m->f0 || !m->au || !m->av || !m->vis ||
      (p->relief == BTF_SIM_RELIEF_WEAVE && !m->fib)) {
    free(ax);
    return btf_error_set(err, BTF_ENOMEM, "sim: out of memory for %d relief points", n);
  }
  switch (p->relief) {
  case BTF_SIM_RELIEF_LEATHER: relief_leather(m, ax); break;
  case BTF_SIM_RELIEF_WEAVE: relief_weave(m, ax); break;
  case BTF_SIM_RELIEF_HAMMERED: relief_hammered(m, ax); break;
  case BTF_SIM_RELIEF_BRUSHED: relief_brushed(m, ax); break;
  default: relief_simple(m, ax); break;
  }
  double hsum = 0;
  m->h_min = m->h_max = m->height[0];
  for (int i = 0; i < n; i++) {
    m->h_min = fminf(m->h_min, m->height[i]);
    m->h_max = fmaxf(m->h_max, m->height[i]);
    hsum += m->height[i];
  }
  m->h_ref = (float)(hsum / n);
  double hr = m->h_max - m->h_min;
  int W = m->rig.width, H = m->rig.height, ss = m->ss;
  double asum[3] = {0, 0, 0};
  for (int Y = 0; Y < m->hh; Y++)
    for (int X = 0; X < m->hw; X++) {
      int pt = Y * m->hw + X;
      const float *h = m->height;
      double gx = (h[Y * m->hw + wrapi(X + 1, m->hw)] - h[Y * m->hw + wrapi(X - 1, m->hw)]) * ss / 2;
      double gy = (h[wrapi(Y + 1, m->hh) * m->hw + X] - h[wrapi(Y - 1, m->hh) * m->hw + X]) * ss / 2;
      double nl = sqrt(gx * gx + gy * gy + 1), nv[3] = {-gx / nl, -gy / nl, 1 / nl};
      double tv[3] = {ax[pt].tx, ax[pt].ty, 0}, tn = tv[0] * nv[0] + tv[1] * nv[1];
      for (int k = 0; k < 3; k++) tv[k] -= tn * nv[k];
      double tl = sqrt(tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2]);
      for (int k = 0; k < 3; k++) {
        m->nrm[3 * pt + k] = (float)nv[k];
        m->tng[3 * pt + k] = (float)(tv[k] / tl);
      }
      double u = (X + 0.5) / ss, w = (Y + 0.5) / ss;
      /* Cavity: 0 on the highest point, 1 in the deepest. */
      double cav = hr > 1e-9 ? (m->h_max - h[pt]) / hr : 0;
      double cdark = 1 + (p->cavity_dark - 1) * pow(cav, 1.5);
      double mott = 1 + p->albedo_var * fbm(p->seed, 61, u, w, W, H, 4.0);
      double mix2 = ax[pt].mix2;
      if (p->relief == BTF_SIM_RELIEF_LEATHER) mix2 = cav;  /* dye pools in creases */
      for (int k = 0; k < 3; k++) {
        double a = (p->albedo_rgb[k] * (1 - mix2) + p->albedo2_rgb[k] * mix2) * mott * cdark * ax[pt].var;
        if (mix2 < 0) a = BACKING_ALBEDO;
        m->alb[3 * pt + k] = (float)fmin(0.95, fmax(0.003, a));
        asum[k] += m->alb[3 * pt + k];
        double f0 = p->f0_rgb[k];
        if (p->relief == BTF_SIM_RELIEF_HAMMERED || p->relief == BTF_SIM_RELIEF_BRUSHED)
          f0 *= 1 - 0.15 * ax[pt].mix2;  /* tarnish patches */
        m->f0[3 * pt + k] = (float)fmin(1, fmax(0, f0));
      }
      double av = 1 + p->alpha_var * fbm(p->seed, 63, u, w, W, H, 3.0);
      double ac = 1 + (p->alpha_cavity - 1) * cav;
      if (m->fib) m->fib[pt] = ax[pt].mix2 < 0 ? 0.0f : 1.0f;
      m->au[pt] = (float)fmin(1, fmax(0.02, p->alpha_u * av * ac));
      m->av[pt] = (float)fmin(1, fmax(0.02, p->alpha_v * av * ac));
    }
  for (int k = 0; k < 3; k++) m->alb_mean[k] = (float)(asum[k] / n);
  free(ax);
  if (m->fib) {
    /* The fibres' index is the one the fabric's F0 was drawn from (n
     * 1.45-1.58: cotton, silk, wool, nylon, polyester); the longitudinal
     * roughness is a stateless draw from the seed, so the parameter draws
     * of every class stay as they were. */
    double r0 = sqrt(p->f0_rgb[1]);
    m->fib_eta = (float)((1 + r0) / (1 - r0));
    m->fib_beta_rad = (float)(BTF_SIM_FIBRE_BETA_DEG(btf_sim__hash01(p->seed, 0, 0, 71)) * M_PI / 180);
  }

  /* Horizon map, then ambient visibility from it: 3 cosine-weighted
   * elevation strata x 16 azimuths. */
  m->horizon = malloc((size_t)n * m->n_az * sizeof(float));
  if (!m->horizon) return btf_error_set(err, BTF_ENOMEM, "sim: out of memory for horizon map");
  double h_floor = 1e9;
  for (int r = 0; r < m->rig.n_rot; r++)
    for (int l = 0; l < m->rig.n_led; l++) {
      double d[3];
      btf_rig_light_dir(&m->rig, r, l, d);
      double st = hypot(d[0], d[1]);
      if (st > 1e-9) h_floor = fmin(h_floor, d[2] / st - m->tan_penumbra);
    }
  /* The ambient strata below need horizons up to their own slopes. */
  h_floor = fmin(h_floor, sqrt(1 - 2.5 / 3) / sqrt(2.5 / 3) - m->tan_penumbra);
  for (int pt = 0; pt < n; pt++)
    for (int az = 0; az < m->n_az; az++)
      m->horizon[(size_t)az * n + pt] = march_horizon(m, pt, az, h_floor);
  for (int pt = 0; pt < n; pt++) {
    double v = 0;
    for (int k = 0; k < 3; k++) {
      double s2 = (k + 0.5) / 3, z = sqrt(1 - s2), sr = sqrt(s2);
      for (int j = 0; j < 16; j++) {
        double ph = 2 * M_PI * (j + k / 3.0) / 16, d[3] = {sr * cos(ph), sr * sin(ph), z};
        v += btf_sim__vis(m, pt, d);
      }
    }
    m->vis[pt] = (float)(v / 48);
  }
  return 0;
}

/* ---- JSON provenance ------------------------------------------------------ */
static json_t *vec3(const double *v) { return json_pack("[fff]", v[0], v[1], v[2]); }

char *btf_sim_material_json(const btf_sim_material_t *m)
{
  const btf_sim_params_t *p = &m->p;
  static const char *const relief_names[] = {"flat", "leather", "weave", "hammered", "brushed", "pit"};
  char seed_hex[24];
  snprintf(seed_hex, sizeof seed_hex, "%016llx", (unsigned long long)p->seed);
  json_t *o = json_object();
  json_object_set_new(o, "generator", json_string("btfd sim v1"));
  json_object_set_new(o, "model",
      json_string("ray-cast height field; anisotropic GGX + height-correlated Smith + Schlick; "
                  "Oren-Nayar diffuse; soft ray-marched shadows; one-bounce interreflection "
                  "rho*rho_mean/pi*(1-V)*E_nbr; stray-light floor; radiance per unit LED irradiance"));
  json_object_set_new(o, "class", json_string(p->cls));
  json_object_set_new(o, "seed", json_string(seed_hex));
  json_object_set_new(o, "relief", json_string(p->relief >= 0 && p->relief <= 5 ? relief_names[p->relief] : "?"));
  json_object_set_new(o, "variant", json_integer(p->variant));
  json_object_set_new(o, "units", json_string("lengths and heights in texels, angles in degrees, colours linear RGB"));
  json_object_set_new(o, "feature_texel", json_real(p->feature_texel));
  json_object_set_new(o, "depth_texel", json_real(p->depth_texel));
  json_object_set_new(o, "crease_frac", json_real(p->crease_frac));
  json_object_set_new(o, "fine_depth_texel", json_real(p->fine_depth_texel));
  json_object_set_new(o, "pore_density_per_texel2", json_real(p->pore_density));
  json_object_set_new(o, "pore_radius_texel", json_real(p->pore_radius_texel));
  json_object_set_new(o, "pore_depth_texel", json_real(p->pore_depth_texel));
  json_object_set_new(o, "dir", json_pack("[ii]", p->dir_a, p->dir_b));
  json_object_set_new(o, "albedo_rgb", vec3(p->albedo_rgb));
  json_object_set_new(o, "albedo2_rgb", vec3(p->albedo2_rgb));
  json_object_set_new(o, "albedo_var", json_real(p->albedo_var));
  json_object_set_new(o, "cavity_dark", json_real(p->cavity_dark));
  json_object_set_new(o, "f0_rgb", vec3(p->f0_rgb));
  json_object_set_new(o, "alpha_u", json_real(p->alpha_u));
  json_object_set_new(o, "alpha_v", json_real(p->alpha_v));
  json_object_set_new(o, "alpha_var", json_real(p->alpha_var));
  json_object_set_new(o, "alpha_cavity", json_real(p->alpha_cavity));
  json_object_set_new(o, "spec_weight", json_real(p->spec_weight));
  json_object_set_new(o, "oren_nayar_sigma_deg", json_real(p->on_sigma_deg));
  json_object_set_new(o, "penumbra_deg", json_real(p->penumbra_deg));
  json_object_set_new(o, "interrefl", json_real(p->interrefl));
  json_object_set_new(o, "floor_irradiance", json_real(p->floor_irr));
  if (m->fib) {
    json_object_set_new(o, "fibre_eta", json_real(m->fib_eta));
    json_object_set_new(o, "fibre_beta_deg", json_real(m->fib_beta_rad * 180 / M_PI));
  }
  json_object_set_new(o, "grid_per_texel", json_integer(m->ss));
  json_object_set_new(o, "rays_per_texel", json_integer(m->ps * m->ps));
  json_object_set_new(o, "height_range_texel", json_pack("[ff]", (double)m->h_min, (double)m->h_max));
  char *s = json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(10));
  json_decref(o);
  return s;
}
