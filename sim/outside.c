/* outside.c — the outside generator (model in outside.h, ranges in
 * sim/README.md): a second material family that shares no code with
 * material.c and render.c, so a basis learnt from their database meets
 * samples it has never seen.
 *
 * Relief and attributes live on a periodic grid of OG_SS points per texel
 * axis; grid point (X, Y) sits at texel coordinate (X, Y) / OG_SS, and every
 * lookup wraps (the sample tiles). Heights are bilinear between grid points;
 * normals are central differences at the points, interpolated and
 * renormalised. A pixel is ps x ps rays through the plane z = h_mean,
 * marched down to the first hit and refined by bisection.
 *
 * Shadows: per (rotation, LED, disk point) a map of shadow heights, one
 * march per grid point toward the light (og_shadow_height); a hit is lit
 * iff it lies at or above the map's bilinear value there, so the test is
 * binary (hard) and one rotation's maps serve all its cameras.
 *
 * Precision: geometry and shading in double, the entry stored as float.
 * Cost per rotation: n_led x n_disk x n_grid marches of at most
 * (h_max - h_min) / tan(elevation) / step steps, then n_cam x n_led x n_ray
 * BRDF evaluations (`small`: 198 x 4096 and 11 x 198 x 4096). Every task
 * writes its own output and sums in a fixed order, so the bytes do not
 * depend on the thread count.
 */
#include "sim/outside.h"

#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define OG_SS 4                /* grid points per texel axis */
#define OG_BIAS 1e-6           /* texels: a shadow ray must pass this far below the surface */
#define OG_GOLDEN 2.399963229728653 /* golden angle, radians */

/* ---- hash and random numbers ---------------------------------------------
 * Stateless lattice values: the MurmurHash3 64-bit finaliser over (seed,
 * stream, i, j). Parameter draws: PCG32 (O'Neill's XSH-RR), 53-bit doubles
 * from two outputs. Both are this file's own. */
static uint64_t og_fmix(uint64_t k)
{
  k ^= k >> 33;
  k *= 0xff51afd7ed558ccdULL;
  k ^= k >> 33;
  k *= 0xc4ceb9fe1a85ec53ULL;
  k ^= k >> 33;
  return k;
}

static double og_lattice(uint64_t seed, unsigned stream, int64_t i, int64_t j)
{
  uint64_t k = og_fmix(seed + 0x2545F4914F6CDD1DULL * (stream + 1u));
  k = og_fmix(k ^ ((uint64_t)i * 0xD6E8FEB86659FD93ULL));
  k = og_fmix(k ^ ((uint64_t)j * 0xA0761D6478BD642FULL + 0x3C6EF372FE94F82BULL));
  return (double)(k >> 11) * 0x1.0p-53;
}

typedef struct og_pcg { uint64_t state, inc; } og_pcg_t;

static uint32_t og_pcg32(og_pcg_t *r)
{
  uint64_t old = r->state;
  r->state = old * 6364136223846793005ULL + r->inc;
  uint32_t xs = (uint32_t)(((old >> 18) ^ old) >> 27), rot = (uint32_t)(old >> 59);
  return (xs >> rot) | (xs << ((32 - rot) & 31));
}

static void og_pcg_seed(og_pcg_t *r, uint64_t seed, uint64_t stream)
{
  r->state = 0;
  r->inc = (stream << 1) | 1;
  og_pcg32(r);
  r->state += seed;
  og_pcg32(r);
}

static double og_u01(og_pcg_t *r)
{
  uint64_t a = og_pcg32(r) >> 5, b = og_pcg32(r) >> 6;
  return ((double)a * 67108864.0 + (double)b) * 0x1.0p-53;
}
static double og_uni(og_pcg_t *r, double a, double b) { return a + (b - a) * og_u01(r); }
static double og_loguni(og_pcg_t *r, double a, double b) { return a * pow(b / a, og_u01(r)); }

static long og_wrap(long i, long n)
{
  long k = i % n;
  return k < 0 ? k + n : k;
}

/* ---- classes and parameters ---------------------------------------------- */
enum { OG_A, OG_B, OG_BRIGHT, OG_DARK, OG_DRAWN, OG_N_CLASS };
static const char *const og_classes[OG_N_CLASS] = {"outside-a", "outside-b", "outside-bright",
                                                   "outside-dark", "outside"};

static int og_class_index(const char *cls)
{
  for (int i = 0; cls && i < OG_N_CLASS; i++)
    if (!strcmp(cls, og_classes[i])) return i;
  return -1;
}

int btf_outside_class_count(void) { return OG_N_CLASS; }
const char *btf_outside_class_name(int i) { return i >= 0 && i < OG_N_CLASS ? og_classes[i] : NULL; }

int btf_outside_class_default_count(const char *cls)
{
  int i = og_class_index(cls);
  return i < 0 ? 0 : i == OG_DRAWN ? 8 : 1;
}

uint64_t btf_outside_sample_seed(const char *cls, uint64_t set_seed, int k)
{
  int i = og_class_index(cls);
  if (i < 0) return 0;
  return og_fmix(og_fmix(set_seed ^ (0x9FB21C651E98DF25ULL * (uint64_t)(i + 1))) +
                 (uint64_t)k);
}

/* The neutral floor: 1e-4 of the leather database's median radiance
 * (0.0093 at `tiny`, 0.0095 at `small`, medians of the 12 samples). */
#define OG_AMBIENT 1.0e-6

/* outside-a: glossy tan, pebbles merged into broad plateaus under a fine
 * wrinkle, a sharp clear finish, LED disk of 3 degrees (soft-ish shadows). */
static const btf_outside_params_t og_preset_a = {
  .cls = "outside-a", .relief = BTF_OUTSIDE_RELIEF_PEBBLES,
  .pebble_density = 0.35, .pebble_sigma_texel = 0.9, .pebble_height_texel = 0.35,
  .cap_texel = 0.3, .wrinkle_texel = 0.1, .wrinkle_cell_texel = 1.0,
  .albedo_rgb = {0.42, 0.27, 0.15}, .albedo_var = 0.15, .cavity_dark = 0.6,
  .f0 = 0.06, .spec_rgb = {1, 1, 1}, .beckmann_m = 0.003,
  .led_radius_deg = 3.0, .ambient = OG_AMBIENT};

/* outside-b: dark grey, tall isolated quill-like bumps on a flat ground
 * (deep valleys), point LEDs: hard cast shadows. */
static const btf_outside_params_t og_preset_b = {
  .cls = "outside-b", .relief = BTF_OUTSIDE_RELIEF_PEBBLES,
  .pebble_density = 0.1, .pebble_sigma_texel = 1.0, .pebble_height_texel = 1.4,
  .cap_texel = 0, .wrinkle_texel = 0.1, .wrinkle_cell_texel = 1.0,
  .albedo_rgb = {0.055, 0.055, 0.06}, .albedo_var = 0.1, .cavity_dark = 0.5,
  .f0 = 0.045, .spec_rgb = {1, 1, 1}, .beckmann_m = 0.012,
  .led_radius_deg = 0.0, .ambient = OG_AMBIENT};

int btf_outside_params_check(const btf_outside_params_t *p, btf_error_t *err)
{
  const char *bad = NULL;
  if (!p) bad = "params";
  else if (p->relief < BTF_OUTSIDE_RELIEF_PEBBLES || p->relief > BTF_OUTSIDE_RELIEF_COLUMN)
    bad = "relief";
  else if (p->relief == BTF_OUTSIDE_RELIEF_PEBBLES &&
           (!(p->pebble_density >= 0 && p->pebble_density <= 16) ||
            !(p->pebble_sigma_texel > 0.05 && p->pebble_sigma_texel <= 16) ||
            !(fabs(p->pebble_height_texel) <= 16) || !(p->cap_texel >= 0 && p->cap_texel <= 16)))
    bad = "pebble_*";
  else if (p->relief == BTF_OUTSIDE_RELIEF_PEBBLES &&
           (!(fabs(p->wrinkle_texel) <= 4) || !(p->wrinkle_cell_texel > 0.25)))
    bad = "wrinkle_*";
  else if (p->relief == BTF_OUTSIDE_RELIEF_COLUMN &&
           (!isfinite(p->column_x) || !isfinite(p->column_y) || !(p->column_r > 0) ||
            !(p->column_h >= 0 && p->column_h <= 64)))
    bad = "column_*";
  else if (!(p->albedo_rgb[0] >= 0 && p->albedo_rgb[0] <= 1) ||
           !(p->albedo_rgb[1] >= 0 && p->albedo_rgb[1] <= 1) ||
           !(p->albedo_rgb[2] >= 0 && p->albedo_rgb[2] <= 1))
    bad = "albedo_rgb";
  else if (!(p->albedo_var >= 0 && p->albedo_var < 1) ||
           !(p->cavity_dark >= 0 && p->cavity_dark <= 1))
    bad = "albedo_var or cavity_dark";
  else if (!(p->f0 >= 0 && p->f0 < 1)) bad = "f0";
  else if (!(p->spec_rgb[0] >= 0 && p->spec_rgb[0] <= 1) ||
           !(p->spec_rgb[1] >= 0 && p->spec_rgb[1] <= 1) ||
           !(p->spec_rgb[2] >= 0 && p->spec_rgb[2] <= 1))
    bad = "spec_rgb";
  else if (!(p->beckmann_m >= 0.002 && p->beckmann_m <= 2)) bad = "beckmann_m";
  else if (!(p->led_radius_deg >= 0 && p->led_radius_deg <= 20)) bad = "led_radius_deg";
  else if (!(p->ambient > 0 && isfinite(p->ambient))) bad = "ambient";
  return bad ? btf_error_set(err, BTF_EINVAL, "outside: parameter %s out of range", bad) : 0;
}

int btf_outside_params_draw(uint64_t seed, btf_outside_params_t *p, btf_error_t *err)
{
  if (!p) return btf_error_set(err, BTF_EINVAL, "outside: params is NULL");
  og_pcg_t r;
  og_pcg_seed(&r, seed, 0x6f757473696465ULL);
  memset(p, 0, sizeof *p);
  snprintf(p->cls, sizeof p->cls, "outside");
  p->seed = seed;
  p->relief = BTF_OUTSIDE_RELIEF_PEBBLES;
  /* Relief: pebbles 0.6-1.5 texels wide, 0.2-1.5 times as tall; half of
   * the samples merge them into plateaus (cap), half keep them apart. */
  p->pebble_density = og_uni(&r, 0.08, 0.4);
  p->pebble_sigma_texel = og_uni(&r, 0.6, 1.5);
  p->pebble_height_texel = og_uni(&r, 0.2, 1.5) * p->pebble_sigma_texel;
  p->cap_texel = og_u01(&r) < 0.5 ? 0 : og_uni(&r, 0.5, 1.0) * p->pebble_height_texel;
  p->wrinkle_texel = og_uni(&r, 0.0, 0.12);
  p->wrinkle_cell_texel = og_uni(&r, 0.8, 3.0);
  /* Albedo: value log-uniform from near black to pale, a random hue of
   * saturation up to 0.6 around it (channel mean = value). */
  double val = og_loguni(&r, 0.015, 0.75), hue = og_uni(&r, 0, 2 * M_PI),
         sat = og_uni(&r, 0, 0.6);
  for (int c = 0; c < 3; c++) {
    double a = val * (1 + sat * cos(hue - 2 * M_PI * c / 3));
    p->albedo_rgb[c] = a > 0.95 ? 0.95 : a;
  }
  p->albedo_var = og_uni(&r, 0.0, 0.25);
  p->cavity_dark = og_uni(&r, 0.4, 1.0);
  p->beckmann_m = og_loguni(&r, 0.003, 0.5);
  if (og_u01(&r) < 0.125) { /* metallised finish, tinted */
    p->f0 = og_uni(&r, 0.5, 0.9);
    for (int c = 0; c < 3; c++) p->spec_rgb[c] = og_uni(&r, 0.6, 1.0);
  } else {
    p->f0 = og_uni(&r, 0.03, 0.07);
    for (int c = 0; c < 3; c++) p->spec_rgb[c] = 1;
  }
  p->led_radius_deg = og_u01(&r) < 0.5 ? 0 : og_uni(&r, 1.0, 5.0);
  p->ambient = og_loguni(&r, 0.5, 2.0) * OG_AMBIENT;
  return btf_outside_params_check(p, err);
}

int btf_outside_params_class(const char *cls, uint64_t seed, btf_outside_params_t *p,
                             btf_error_t *err)
{
  int i = og_class_index(cls);
  if (i < 0 || !p)
    return btf_error_set(err, BTF_ENOTFOUND,
                         "outside: unknown class '%s' (known: outside-a, outside-b, "
                         "outside-bright, outside-dark, outside)", cls ? cls : "(null)");
  if (i == OG_DRAWN) return btf_outside_params_draw(seed, p, err);
  /* outside-bright and outside-dark are outside-a and outside-b with
   * another finish. */
  static const btf_outside_params_t *const presets[OG_DRAWN] = {
    [OG_A] = &og_preset_a, [OG_B] = &og_preset_b,
    [OG_BRIGHT] = &og_preset_a, [OG_DARK] = &og_preset_b};
  *p = *presets[i];
  snprintf(p->cls, sizeof p->cls, "%s", og_classes[i]);
  switch (i) {
  case OG_BRIGHT: { /* outside-a's relief laminated with a gold metal foil, mirror-like */
    static const double albedo[3] = {0.10, 0.07, 0.04}, tint[3] = {1, 0.85, 0.6};
    memcpy(p->albedo_rgb, albedo, sizeof albedo);
    memcpy(p->spec_rgb, tint, sizeof tint);
    p->f0 = 0.8;
    p->beckmann_m = 0.01;
    p->led_radius_deg = 1.5;
    break;
  }
  case OG_DARK: /* outside-b reflecting a hundredth, both lobes */
    for (int c = 0; c < 3; c++) {
      p->albedo_rgb[c] *= 0.01;
      p->spec_rgb[c] *= 0.01;
    }
    break;
  }
  p->seed = seed;
  return btf_outside_params_check(p, err);
}

/* ---- the BRDF -------------------------------------------------------------- */
double btf_outside_beckmann(double cos_h, double m)
{
  if (!(cos_h > 0)) return 0;
  double c2 = cos_h * cos_h, t2 = (1 - c2) / c2;
  return exp(-t2 / (m * m)) / (M_PI * m * m * c2 * c2);
}

/* Unpolarised Fresnel reflectance of a dielectric of index eta >= 1 for
 * light arriving from outside at cos(incidence) c, from its s and p
 * amplitudes. eta = 1 reflects nothing. */
static double og_fresnel(double eta, double c)
{
  double st2 = (1 - c * c) / (eta * eta), ct = st2 < 1 ? sqrt(1 - st2) : 0;
  double rs = (c - eta * ct) / (c + eta * ct), rp = (ct - eta * c) / (ct + eta * c);
  return 0.5 * (rs * rs + rp * rp);
}

static double og_eta(double f0)
{
  double s = sqrt(f0);
  return (1 + s) / (1 - s);
}

/* Cook-Torrance specular factor F D G / (4 nl nv) from the cosines that
 * fix it: nl = n.l, nv = n.v (both > 0), nh = n.h and vh = v.h = l.h =
 * |l + v| / 2 (one value for both, so the factor is symmetric in l, v). */
static double og_spec(double eta, double m, double nl, double nv, double nh, double vh)
{
  if (!(nh > 0) || !(vh > 0)) return 0;
  double g = 2 * nh / vh, G = g * nv < g * nl ? g * nv : g * nl;
  if (G > 1) G = 1;
  return og_fresnel(eta, vh) * btf_outside_beckmann(nh, m) * G / (4 * nl * nv);
}

void btf_outside_brdf(const btf_outside_params_t *p, const double l[3], const double v[3],
                      double f[3])
{
  f[0] = f[1] = f[2] = 0;
  if (!(l[2] > 0) || !(v[2] > 0)) return;
  double hx = l[0] + v[0], hy = l[1] + v[1], hz = l[2] + v[2];
  double hn = sqrt(hx * hx + hy * hy + hz * hz);
  double s = hn > 0 ? og_spec(og_eta(p->f0), p->beckmann_m, l[2], v[2], hz / hn, 0.5 * hn) : 0;
  for (int c = 0; c < 3; c++) f[c] = p->albedo_rgb[c] / M_PI + p->spec_rgb[c] * s;
}

/* ---- the sample: grids ------------------------------------------------------ */
struct btf_outside {
  btf_rig_t rig;
  btf_outside_params_t p;
  int gw, gh, ps;            /* grid points per axis; pixel rays per texel axis */
  double *h;                 /* [gh][gw] height, texels */
  double *nrm;               /* [gh][gw][3] unit normal */
  double *rho;               /* [gh][gw][3] Lambertian albedo */
  double h_min, h_max, h_mean;
  double eta;                /* Fresnel index from f0 */
};

/* The four grid points around texel point (x, y), wrapping, and their
 * bilinear weights (order: x0y0, x1y0, x0y1, x1y1). */
static inline void og_cell(const btf_outside_t *o, double x, double y, long idx[4], double w[4])
{
  double gx = x * OG_SS, gy = y * OG_SS, fx = floor(gx), fy = floor(gy);
  double tx = gx - fx, ty = gy - fy;
  long x0 = og_wrap((long)fx, o->gw), y0 = og_wrap((long)fy, o->gh);
  long x1 = x0 + 1 == o->gw ? 0 : x0 + 1, y1 = y0 + 1 == o->gh ? 0 : y0 + 1;
  idx[0] = y0 * o->gw + x0, idx[1] = y0 * o->gw + x1;
  idx[2] = y1 * o->gw + x0, idx[3] = y1 * o->gw + x1;
  w[0] = (1 - tx) * (1 - ty), w[1] = tx * (1 - ty), w[2] = (1 - tx) * ty, w[3] = tx * ty;
}

/* Bilinear value of a grid (the heights, or a shadow map) at (x, y). */
static inline double og_bilerp(const btf_outside_t *o, const double *grid, double x, double y)
{
  long idx[4];
  double w[4];
  og_cell(o, x, y, idx, w);
  return w[0] * grid[idx[0]] + w[1] * grid[idx[1]] + w[2] * grid[idx[2]] + w[3] * grid[idx[3]];
}

static double og_height(const btf_outside_t *o, double x, double y) { return og_bilerp(o, o->h, x, y); }

/* Bilinear normal (renormalised) and albedo at (x, y). */
static void og_attr(const btf_outside_t *o, double x, double y, double n[3], double rho[3])
{
  long idx[4];
  double w[4];
  og_cell(o, x, y, idx, w);
  for (int c = 0; c < 3; c++) {
    n[c] = rho[c] = 0;
    for (int k = 0; k < 4; k++) {
      n[c] += w[k] * o->nrm[3 * idx[k] + c];
      rho[c] += w[k] * o->rho[3 * idx[k] + c];
    }
  }
  double len = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  if (len > 0) for (int c = 0; c < 3; c++) n[c] /= len;
  else n[0] = n[1] = 0, n[2] = 1;
}

/* Periodic value noise in [-1, 1]: a lattice of nx x ny cells over the
 * tile, quintic-faded bilinear between hashed corner values. */
static double og_value_noise(uint64_t seed, unsigned stream, double u, double w, long nx, long ny)
{
  double fu = floor(u), fw = floor(w), a = u - fu, b = w - fw;
  a = a * a * a * (a * (a * 6 - 15) + 10);
  b = b * b * b * (b * (b * 6 - 15) + 10);
  long i0 = og_wrap((long)fu, nx), j0 = og_wrap((long)fw, ny);
  long i1 = i0 + 1 == nx ? 0 : i0 + 1, j1 = j0 + 1 == ny ? 0 : j0 + 1;
  double v00 = og_lattice(seed, stream, i0, j0), v10 = og_lattice(seed, stream, i1, j0);
  double v01 = og_lattice(seed, stream, i0, j1), v11 = og_lattice(seed, stream, i1, j1);
  return 2 * ((1 - b) * ((1 - a) * v00 + a * v10) + b * ((1 - a) * v01 + a * v11)) - 1;
}

/* Two octaves of value noise whose first lattice spacing is about cell
 * texels (rounded so it tiles), at texel point (x, y); amplitude ~1. */
static double og_fractal(const btf_outside_t *o, unsigned stream, double cell, double x, double y)
{
  int W = o->rig.width, H = o->rig.height;
  long nx = lround(W / cell), ny = lround(H / cell);
  if (nx < 1) nx = 1;
  if (ny < 1) ny = 1;
  double s = 0, amp = 1;
  for (int oct = 0; oct < 2; oct++, nx *= 2, ny *= 2, amp *= 0.5)
    s += amp * og_value_noise(o->p.seed, stream + oct, x * nx / W, y * ny / H, nx, ny);
  return s / 1.5;
}

static void og_relief_pebbles(btf_outside_t *o)
{
  const btf_outside_params_t *p = &o->p;
  int W = o->rig.width, H = o->rig.height, gw = o->gw, gh = o->gh;
  og_pcg_t r;
  og_pcg_seed(&r, p->seed, 0x7065626c6573ULL);
  long n = lround(p->pebble_density * W * H);
  for (long k = 0; k < n; k++) {
    double cx = og_u01(&r) * W, cy = og_u01(&r) * H;
    double sg = p->pebble_sigma_texel * og_uni(&r, 0.6, 1.4);
    double amp = p->pebble_height_texel * og_uni(&r, 0.5, 1.5);
    /* Every grid offset inside 3.5 sigma is one periodic image of the
     * pebble; a pebble wider than the tile adds itself more than once. */
    long R = (long)ceil(3.5 * sg * OG_SS);
    long gx0 = lround(cx * OG_SS), gy0 = lround(cy * OG_SS);
    double inv = 1 / (2 * sg * sg);
    for (long dy = -R; dy <= R; dy++) {
      long Y = og_wrap(gy0 + dy, gh);
      double ey = (double)(gy0 + dy) / OG_SS - cy;
      for (long dx = -R; dx <= R; dx++) {
        double ex = (double)(gx0 + dx) / OG_SS - cx;
        o->h[Y * gw + og_wrap(gx0 + dx, gw)] += amp * exp(-(ex * ex + ey * ey) * inv);
      }
    }
  }
  for (long i = 0; i < (long)gw * gh; i++) {
    double x = (double)(i % gw) / OG_SS, y = (double)(i / gw) / OG_SS;
    double s = o->h[i];
    if (p->cap_texel > 0) s = p->cap_texel * tanh(s / p->cap_texel);
    o->h[i] = s + p->wrinkle_texel * og_fractal(o, 1, p->wrinkle_cell_texel, x, y);
  }
}

static void og_relief_column(btf_outside_t *o)
{
  const btf_outside_params_t *p = &o->p;
  int W = o->rig.width, H = o->rig.height;
  for (long Y = 0; Y < o->gh; Y++)
    for (long X = 0; X < o->gw; X++) {
      /* nearest periodic image of the centre */
      double dx = (double)X / OG_SS - p->column_x, dy = (double)Y / OG_SS - p->column_y;
      dx -= W * floor(dx / W + 0.5);
      dy -= H * floor(dy / H + 0.5);
      o->h[Y * o->gw + X] = dx * dx + dy * dy <= p->column_r * p->column_r ? p->column_h : 0;
    }
}

static int og_build(btf_outside_t *o)
{
  const btf_outside_params_t *p = &o->p;
  size_t n = (size_t)o->gw * o->gh;
  o->h = calloc(n, sizeof *o->h);
  o->nrm = malloc(3 * n * sizeof *o->nrm);
  o->rho = malloc(3 * n * sizeof *o->rho);
  if (!o->h || !o->nrm || !o->rho) return BTF_ENOMEM;
  if (p->relief == BTF_OUTSIDE_RELIEF_PEBBLES) og_relief_pebbles(o);
  else if (p->relief == BTF_OUTSIDE_RELIEF_COLUMN) og_relief_column(o);
  o->h_min = o->h_max = o->h[0];
  double sum = 0;
  for (size_t i = 0; i < n; i++) {
    if (o->h[i] < o->h_min) o->h_min = o->h[i];
    if (o->h[i] > o->h_max) o->h_max = o->h[i];
    sum += o->h[i];
  }
  o->h_mean = sum / (double)n;
  double range = o->h_max - o->h_min;
  for (long Y = 0; Y < o->gh; Y++)
    for (long X = 0; X < o->gw; X++) {
      long i = Y * o->gw + X;
      long xm = og_wrap(X - 1, o->gw), xp = og_wrap(X + 1, o->gw);
      long ym = og_wrap(Y - 1, o->gh), yp = og_wrap(Y + 1, o->gh);
      double gx = (o->h[Y * o->gw + xp] - o->h[Y * o->gw + xm]) * OG_SS / 2;
      double gy = (o->h[yp * o->gw + X] - o->h[ym * o->gw + X]) * OG_SS / 2;
      double len = sqrt(gx * gx + gy * gy + 1);
      o->nrm[3 * i] = -gx / len;
      o->nrm[3 * i + 1] = -gy / len;
      o->nrm[3 * i + 2] = 1 / len;
      /* Mottling, and cavities darkening toward the lowest point. */
      double x = (double)X / OG_SS, y = (double)Y / OG_SS;
      double mot = p->albedo_var > 0 ? 1 + p->albedo_var * og_fractal(o, 7, 3.0, x, y) : 1;
      double depth = range > 0 ? (o->h_max - o->h[i]) / range : 0;
      double cav = 1 - (1 - p->cavity_dark) * depth * depth;
      for (int c = 0; c < 3; c++) {
        double a = p->albedo_rgb[c] * mot * cav;
        o->rho[3 * i + c] = a < 0 ? 0 : a > 0.95 ? 0.95 : a;
      }
    }
  return 0;
}

int btf_outside_new(const btf_rig_t *rig, const btf_outside_params_t *p, btf_outside_t **out,
                    btf_error_t *err)
{
  *out = NULL;
  if (!rig || rig->width < 1 || rig->height < 1 || rig->n_led < 1 || rig->n_cam < 1 ||
      rig->n_rot < 1)
    return btf_error_set(err, BTF_EINVAL, "outside: bad rig");
  int rc = btf_outside_params_check(p, err);
  if (rc) return rc;
  btf_outside_t *o = calloc(1, sizeof *o);
  if (!o || btf_rig_copy(&o->rig, rig)) {
    free(o);
    return btf_error_set(err, BTF_ENOMEM, "outside: out of memory");
  }
  o->p = *p;
  o->gw = rig->width * OG_SS;
  o->gh = rig->height * OG_SS;
  o->ps = (double)rig->width * rig->height <= 64.0 * 64 ? 4 : 2;
  o->eta = og_eta(p->f0);
  if (og_build(o)) {
    btf_outside_free(o);
    return btf_error_set(err, BTF_ENOMEM, "outside: out of memory");
  }
  *out = o;
  return 0;
}

void btf_outside_free(btf_outside_t *o)
{
  if (!o) return;
  free(o->h);
  free(o->nrm);
  free(o->rho);
  btf_rig_free(&o->rig);
  free(o);
}

const btf_outside_params_t *btf_outside_get_params(const btf_outside_t *o) { return &o->p; }

/* ---- rays -------------------------------------------------------------------- */
/* First hit of the camera ray through (x, y, h_mean) seen from direction v
 * (unit, v[2] > 0): marched down from z = h_max in steps of half a grid
 * cell (horizontally), then 40 bisections of z - h along the ray. */
static void og_cast(const btf_outside_t *o, const double v[3], double x, double y, double hit[3])
{
  double top = (o->h_max - o->h_mean) / v[2], bot = (o->h_min - o->h_mean) / v[2];
  double horiz = hypot(v[0], v[1]);
  double dt = horiz > 0 ? 0.5 / (OG_SS * horiz) : top - bot;
  if (dt > top - bot) dt = top - bot;
  double ta = top, tb = top;
  if (!(dt > 0)) {
    ta = tb = 0;
  } else {
    for (;;) {
      tb = ta - dt < bot ? bot : ta - dt;
      double z = o->h_mean + tb * v[2];
      if (z - og_height(o, x + tb * v[0], y + tb * v[1]) <= 0 || tb <= bot) break;
      ta = tb;
    }
    for (int k = 0; k < 40; k++) { /* gap(ta) > 0 >= gap(tb) */
      double t = 0.5 * (ta + tb), z = o->h_mean + t * v[2];
      if (z - og_height(o, x + t * v[0], y + t * v[1]) > 0) ta = t;
      else tb = t;
    }
  }
  hit[0] = x + tb * v[0];
  hit[1] = y + tb * v[1];
  hit[2] = o->h_mean + tb * v[2];
}

/* Shadow height toward d (unit) over texel point (x, y): the largest
 * h(p + t u) - t tan(elevation) over the march t = k * step, k >= 1 (u the
 * horizontal unit vector toward the light). A point at height z above
 * (x, y) sees the light iff z >= it (up to OG_BIAS): the march stops once
 * even h_max could no longer beat the running maximum. The first step is
 * skipped, so a surface point on a slope that faces the light is not its
 * own occluder. h_min - 1 where nothing can occlude (d straight up). */
static double og_shadow_height(const btf_outside_t *o, double x, double y, const double d[3])
{
  double horiz = hypot(d[0], d[1]), best = o->h_min - 1;
  if (horiz < 1e-12) return best;
  double step = 0.5 / OG_SS, ux = d[0] / horiz * step, uy = d[1] / horiz * step,
         dz = d[2] / horiz * step;
  for (int k = 1;; k++) {
    if (o->h_max - k * dz <= best) return best;
    double s = og_height(o, x + k * ux, y + k * uy) - k * dz;
    if (s > best) best = s;
  }
}

/* Point k of n on the LED's disk, seen from the sample: l tilted by up to
 * tan_r toward a Vogel-spiral point. */
static void og_disk_dir(const double l[3], double tan_r, int k, int n, double d[3])
{
  double e1[3] = {-l[1], l[0], 0}, len = hypot(l[0], l[1]);
  if (len < 1e-12) e1[0] = 1, e1[1] = 0, len = 1;
  e1[0] /= len;
  e1[1] /= len;
  double e2[3] = {l[1] * e1[2] - l[2] * e1[1], l[2] * e1[0] - l[0] * e1[2],
                  l[0] * e1[1] - l[1] * e1[0]};
  double rr = tan_r * sqrt((k + 0.5) / n), ph = k * OG_GOLDEN;
  double a = rr * cos(ph), b = rr * sin(ph), s = 0;
  for (int c = 0; c < 3; c++) {
    d[c] = l[c] + a * e1[c] + b * e2[c];
    s += d[c] * d[c];
  }
  s = sqrt(s);
  for (int c = 0; c < 3; c++) d[c] /= s;
}

/* A pixel ray's hit: point, interpolated normal and albedo, n.v, and the
 * Beckmann m widened by its footprint (og_footprint_m). */
typedef struct og_ray {
  double p[3], n[3], rho[3];
  double nv, m;
} og_ray_t;

/* The pixel ray's footprint is a square of side 2a (a = 1/(2 ps) texel)
 * over which the normal turns. Beckmann is a Gaussian of variance m^2/2
 * per axis in slope space, so the lobe averaged over the footprint is
 * (to first order) Beckmann again with m'^2 = m^2 + 2 var, var the
 * per-axis variance of the slopes over the square: that of the four
 * corners / 3 for a uniform square under a linear slope field. Without it
 * a sharp lobe aliases: one ray near the mirror normal would carry its
 * whole peak, and the brightest entry would grow with the ray count. */
static double og_footprint_m(const btf_outside_t *o, const double p[3], double a)
{
  double sp[4][2], mp = 0, mq = 0, var = 0, n[3], rho[3];
  for (int k = 0; k < 4; k++) {
    og_attr(o, p[0] + (k & 1 ? a : -a), p[1] + (k & 2 ? a : -a), n, rho);
    sp[k][0] = -n[0] / n[2];
    sp[k][1] = -n[1] / n[2];
    mp += 0.25 * sp[k][0];
    mq += 0.25 * sp[k][1];
  }
  for (int k = 0; k < 4; k++)
    var += (sp[k][0] - mp) * (sp[k][0] - mp) + (sp[k][1] - mq) * (sp[k][1] - mq);
  var /= 8 * 3; /* per axis (two axes, four corners), corners -> square */
  return sqrt(o->p.beckmann_m * o->p.beckmann_m + 2 * var);
}

/* ---- one rotation ---------------------------------------------------------------
 * Work of rotation rot, in three passes that each split over threads by a
 * fixed stride (task i to worker i mod T), every task writing only its own
 * output, so nothing depends on T:
 *   rays:   per camera, its ps x ps rays per texel cast into the height field;
 *   maps:   per LED of a chunk and disk point k < n_disk, the shadow height
 *           at every grid point (the maps of one rotation serve all cameras);
 *   shade:  per (camera, LED) one row of n_tx entries: every ray of a texel
 *           is lit iff its hit is at or above the bilinear shadow height of
 *           its disk point's map there; the sum over the rays in ray order.
 * LEDs go in chunks so the maps stay under OG_MAP_BYTES. */
#define OG_MAP_BYTES (64.0 * 1024 * 1024)
#define OG_DISK_POINTS 4

typedef struct og_rot {
  const btf_outside_t *o;
  int rot, led0, n_leds, n_disk, cam0, n_cams;
  og_ray_t *ray;             /* [n_cams][n_px * nr] */
  double *map;               /* [n_leds][n_disk][gh * gw] */
  float *const *blocks;      /* [n_cams], n_led x n_tx each */
  int rc;
} og_rot_t;

typedef void (*og_task_fn)(og_rot_t *c, int i);

typedef struct og_worker_arg {
  og_rot_t *c;
  og_task_fn fn;
  int n, first, stride;
} og_worker_arg_t;

static void *og_worker(void *arg)
{
  og_worker_arg_t *w = arg;
  for (int i = w->first; i < w->n; i += w->stride) w->fn(w->c, i);
  return NULL;
}

static int og_threads_set;

void btf_outside_set_threads(int n) { og_threads_set = n > 0 ? n : 0; }

static int og_threads(void)
{
  int n = og_threads_set;
  if (n <= 0) {
    const char *e = getenv("BTF_SIM_THREADS");
    n = e ? atoi(e) : 0;
  }
  if (n <= 0) n = (int)sysconf(_SC_NPROCESSORS_ONLN);
  return n < 1 ? 1 : n > 64 ? 64 : n;
}

/* Runs fn(c, i) for i < n: worker w takes w, w + T, ...; a worker whose
 * thread did not start runs on the caller after the others. */
static void og_run(og_rot_t *c, og_task_fn fn, int n)
{
  int T = og_threads();
  if (T > n) T = n;
  og_worker_arg_t w[64];
  pthread_t tid[64];
  int started[64] = {0};
  for (int k = 0; k < T; k++) {
    w[k] = (og_worker_arg_t){.c = c, .fn = fn, .n = n, .first = k, .stride = T};
    if (k > 0) started[k] = !pthread_create(&tid[k], NULL, og_worker, &w[k]);
  }
  og_worker(&w[0]);
  for (int k = 1; k < T; k++) {
    if (started[k]) pthread_join(tid[k], NULL);
    else og_worker(&w[k]);
  }
}

static void og_task_rays(og_rot_t *c, int i)
{
  const btf_outside_t *o = c->o;
  int W = o->rig.width, H = o->rig.height, ps = o->ps, nr = ps * ps;
  og_ray_t *ray = c->ray + (size_t)i * W * H * nr;
  double v[3];
  btf_rig_view_dir(&o->rig, c->rot, c->cam0 + i, v);
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      for (int j = 0; j < nr; j++) {
        og_ray_t *q = &ray[(size_t)(y * W + x) * nr + j];
        og_cast(o, v, x + (j % ps + 0.5) / ps, y + (j / ps + 0.5) / ps, q->p);
        og_attr(o, q->p[0], q->p[1], q->n, q->rho);
        q->nv = q->n[0] * v[0] + q->n[1] * v[1] + q->n[2] * v[2];
        q->m = og_footprint_m(o, q->p, 0.5 / ps);
      }
}

static void og_task_map(og_rot_t *c, int i)
{
  const btf_outside_t *o = c->o;
  int led = c->led0 + i / c->n_disk, k = i % c->n_disk;
  size_t n_pt = (size_t)o->gw * o->gh;
  double l[3], d[3];
  btf_rig_light_dir(&o->rig, c->rot, led, l);
  if (c->n_disk > 1) og_disk_dir(l, tan(o->p.led_radius_deg * M_PI / 180), k, c->n_disk, d);
  else memcpy(d, l, sizeof d);
  double *map = c->map + (size_t)i * n_pt;
  for (long Y = 0; Y < o->gh; Y++)
    for (long X = 0; X < o->gw; X++)
      map[Y * o->gw + X] = d[2] > 0 ? og_shadow_height(o, (double)X / OG_SS, (double)Y / OG_SS, d)
                                    : o->h_max + 1; /* disk point below the horizon */
}

static void og_task_shade(og_rot_t *c, int i)
{
  const btf_outside_t *o = c->o;
  const btf_rig_t *rig = &o->rig;
  int ci = i / c->n_leds, li = i % c->n_leds, led = c->led0 + li;
  int n_px = rig->width * rig->height, nr = o->ps * o->ps, nd = c->n_disk;
  size_t n_pt = (size_t)o->gw * o->gh;
  double l[3], v[3], hv[3];
  btf_rig_light_dir(rig, c->rot, led, l);
  btf_rig_view_dir(rig, c->rot, c->cam0 + ci, v);
  for (int k = 0; k < 3; k++) hv[k] = l[k] + v[k];
  double hn = sqrt(hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]);
  const og_ray_t *ray = c->ray + (size_t)ci * n_px * nr;
  const double *maps = c->map + (size_t)li * nd * n_pt;
  float *row = c->blocks[ci] + (size_t)led * btf_rig_n_tx(rig);
  for (int t = 0; t < n_px; t++) {
    double sum[3] = {0, 0, 0};
    /* Which disk point each ray sees turns per texel (a hash), so that
     * neighbouring texels do not share one pattern of the penumbra. */
    int turn = nd > 1 ? (int)(og_lattice(o->p.seed, 11, t, led) * nd) : 0;
    for (int j = 0; j < nr; j++) {
      const og_ray_t *q = &ray[(size_t)t * nr + j];
      double nl = q->n[0] * l[0] + q->n[1] * l[1] + q->n[2] * l[2];
      if (!(nl > 0) || !(q->nv > 0)) continue;
      const double *map = maps + (size_t)((j + turn) % nd) * n_pt;
      if (q->p[2] < og_bilerp(o, map, q->p[0], q->p[1]) - OG_BIAS) continue;
      double nh = (q->n[0] * hv[0] + q->n[1] * hv[1] + q->n[2] * hv[2]) / hn;
      double s = o->p.f0 > 0 ? og_spec(o->eta, q->m, nl, q->nv, nh, 0.5 * hn) : 0;
      for (int k = 0; k < 3; k++) sum[k] += (q->rho[k] / M_PI + o->p.spec_rgb[k] * s) * nl;
    }
    for (int k = 0; k < 3; k++) row[3 * t + k] = (float)(o->p.ambient + sum[k] / nr);
  }
}

/* Renders cameras cam0 .. cam0 + n_cams - 1 of rotation rot into blocks. */
static int og_render_cams(const btf_outside_t *o, int rot, int cam0, int n_cams,
                          float *const *blocks)
{
  const btf_rig_t *rig = &o->rig;
  if (rot < 0 || rot >= rig->n_rot || cam0 < 0 || n_cams < 1 || cam0 + n_cams > rig->n_cam)
    return BTF_ERANGE;
  size_t n_pt = (size_t)o->gw * o->gh, n_ray = (size_t)rig->width * rig->height * o->ps * o->ps;
  og_rot_t c = {.o = o, .rot = rot, .cam0 = cam0, .n_cams = n_cams, .blocks = blocks,
                .n_disk = o->p.led_radius_deg > 0 ? OG_DISK_POINTS : 1};
  int chunk = (int)(OG_MAP_BYTES / ((double)c.n_disk * n_pt * sizeof(double)));
  if (chunk < 1) chunk = 1;
  if (chunk > rig->n_led) chunk = rig->n_led;
  c.ray = malloc((size_t)n_cams * n_ray * sizeof *c.ray);
  c.map = malloc((size_t)chunk * c.n_disk * n_pt * sizeof *c.map);
  if (!c.ray || !c.map) {
    free(c.ray);
    free(c.map);
    return BTF_ENOMEM;
  }
  og_run(&c, og_task_rays, n_cams);
  for (c.led0 = 0; c.led0 < rig->n_led; c.led0 += chunk) {
    c.n_leds = c.led0 + chunk > rig->n_led ? rig->n_led - c.led0 : chunk;
    og_run(&c, og_task_map, c.n_leds * c.n_disk);
    og_run(&c, og_task_shade, n_cams * c.n_leds);
  }
  free(c.ray);
  free(c.map);
  return 0;
}

int btf_outside_render_view(const btf_outside_t *o, int rot, int cam, float *block)
{
  return og_render_cams(o, rot, cam, 1, &block);
}

int btf_outside_render_rotation(const btf_outside_t *o, int rot, float *const *blocks)
{
  return og_render_cams(o, rot, 0, o->rig.n_cam, blocks);
}

/* ---- provenance --------------------------------------------------------------- */
static json_t *og_vec3(const double *v) { return json_pack("[fff]", v[0], v[1], v[2]); }

char *btf_outside_params_json(const btf_outside_params_t *p, const btf_rig_t *rig)
{
  static const char *const relief_names[] = {"pebbles", "flat", "column"};
  /* relief -1: every sample; else only samples of that relief */
#define OG_KEY(k, r) {#k, offsetof(btf_outside_params_t, k), r}
  static const struct { const char *key; size_t off; int relief; } scalars[] = {
    OG_KEY(pebble_density, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(pebble_sigma_texel, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(pebble_height_texel, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(cap_texel, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(wrinkle_texel, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(wrinkle_cell_texel, BTF_OUTSIDE_RELIEF_PEBBLES),
    OG_KEY(column_x, BTF_OUTSIDE_RELIEF_COLUMN), OG_KEY(column_y, BTF_OUTSIDE_RELIEF_COLUMN),
    OG_KEY(column_r, BTF_OUTSIDE_RELIEF_COLUMN), OG_KEY(column_h, BTF_OUTSIDE_RELIEF_COLUMN),
    OG_KEY(albedo_var, -1), OG_KEY(cavity_dark, -1), OG_KEY(f0, -1), OG_KEY(beckmann_m, -1),
    OG_KEY(led_radius_deg, -1), OG_KEY(ambient, -1)};
#undef OG_KEY
  char seed_hex[24];
  snprintf(seed_hex, sizeof seed_hex, "%016llx", (unsigned long long)p->seed);
  json_t *pj = json_object();
  int rl = p->relief >= 0 && p->relief <= BTF_OUTSIDE_RELIEF_COLUMN ? p->relief : -1;
  json_object_set_new(pj, "relief", json_string(rl < 0 ? "?" : relief_names[rl]));
  for (size_t i = 0; i < sizeof scalars / sizeof *scalars; i++)
    if (scalars[i].relief < 0 || scalars[i].relief == p->relief)
      json_object_set_new(pj, scalars[i].key,
                          json_real(*(const double *)((const char *)p + scalars[i].off)));
  json_object_set_new(pj, "albedo_rgb", og_vec3(p->albedo_rgb));
  json_object_set_new(pj, "spec_rgb", og_vec3(p->spec_rgb));
  json_t *o = json_object();
  json_object_set_new(o, "generator", json_string("btfd outside v1"));
  json_object_set_new(o, "model",
      json_string("capped Gaussian pebbles + value-noise wrinkles; Lambert + Cook-Torrance "
                  "(Beckmann widened by the ray footprint, V-cavity, exact dielectric Fresnel); "
                  "hard cast shadows from marched shadow-height maps (LED disk sampled per "
                  "pixel ray); constant ambient floor"));
  json_object_set_new(o, "class", json_string(p->cls));
  json_object_set_new(o, "seed", json_string(seed_hex));
  json_object_set_new(o, "units",
      json_string("lengths and heights in texels, angles in degrees, colours linear RGB, "
                  "radiance per unit LED irradiance"));
  json_object_set_new(o, "params", pj);
  if (rig) {
    int ps = (double)rig->width * rig->height <= 64.0 * 64 ? 4 : 2;
    json_object_set_new(o, "sampling", json_pack("{s:i, s:i}", "grid_per_texel", OG_SS,
                                                 "rays_per_pixel", ps * ps));
  }
  char *s = json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(17));
  json_decref(o);
  return s;
}

/* ---- whole BTFs ----------------------------------------------------------------- */
int btf_outside_render(const btf_rig_t *rig, const btf_outside_params_t *p, btf_data_t *out,
                       btf_error_t *err)
{
  btf_outside_t *o;
  int rc = btf_outside_new(rig, p, &o, err);
  if (rc) return rc;
  char name[BTF_NAME_MAX];
  snprintf(name, sizeof name, "%.40s-%016llx", p->cls, (unsigned long long)p->seed);
  if (btf_data_alloc(out, rig, name)) {
    btf_outside_free(o);
    return btf_error_set(err, BTF_ENOMEM, "outside: out of memory for the BTF");
  }
  float **blocks = malloc((size_t)rig->n_cam * sizeof *blocks);
  rc = blocks ? 0 : BTF_ENOMEM;
  for (int r = 0; !rc && r < rig->n_rot; r++) {
    for (int cam = 0; cam < rig->n_cam; cam++) blocks[cam] = btf_data_view(out, r, cam);
    rc = btf_outside_render_rotation(o, r, blocks);
  }
  free(blocks);
  if (!rc) {
    out->provenance_json = btf_outside_params_json(p, rig);
    if (!out->provenance_json) rc = BTF_ENOMEM;
  }
  btf_outside_free(o);
  if (rc) {
    btf_data_free(out);
    return btf_error_set(err, rc, "outside: rendering: %s", btf_strerror(rc));
  }
  return 0;
}

/* Renders rotation by rotation into one block per camera and stores them
 * (this thread only: the store is not assumed thread-safe); progress in
 * views. */
static int og_write(const char *dir, const btf_rig_t *rig, const btf_outside_params_t *p,
                    const char *name, int pixel, btf_progress_t *prog, double *done,
                    btf_error_t *err)
{
  btf_outside_t *o;
  int rc = btf_outside_new(rig, p, &o, err);
  if (rc) return rc;
  char *json = btf_outside_params_json(p, rig);
  btf_store_t *st = NULL;
  rc = json ? btf_store_create(dir, rig, pixel, name, json, &st, err)
            : btf_error_set(err, BTF_ENOMEM, "outside: out of memory");
  free(json);
  size_t per = (size_t)rig->n_led * btf_rig_n_tx(rig);
  float **blocks = calloc((size_t)rig->n_cam, sizeof *blocks);
  if (!rc && !blocks) rc = btf_error_set(err, BTF_ENOMEM, "outside: out of memory");
  for (int i = 0; !rc && i < rig->n_cam; i++)
    if (!(blocks[i] = btf_alloc(per * sizeof(float))))
      rc = btf_error_set(err, BTF_ENOMEM, "outside: out of memory for view blocks");
  for (int r = 0; !rc && r < rig->n_rot; r++) {
    rc = btf_outside_render_rotation(o, r, blocks);
    if (rc) btf_error_set(err, rc, "outside: rendering %s: %s", name, btf_strerror(rc));
    for (int cam = 0; !rc && cam < rig->n_cam; cam++)
      rc = btf_store_write_view(st, r, cam, blocks[cam], err);
    *done += rig->n_cam;
    if (prog) btf_progress_update(prog, *done);
  }
  for (int i = 0; blocks && i < rig->n_cam; i++) btf_free(blocks[i]);
  free(blocks);
  btf_outside_free(o);
  if (rc) {
    if (st) btf_store_discard(st);
    return rc;
  }
  return btf_store_close(st, err);
}

int btf_outside_write(const char *dir, const btf_rig_t *rig, const btf_outside_params_t *p,
                      const char *name, int pixel, btf_error_t *err)
{
  double done = 0;
  return og_write(dir, rig, p, name, pixel, NULL, &done, err);
}

int btf_outside_synth(const char *outdir, const btf_rig_t *rig, const char *cls, int count,
                      uint64_t seed, int pixel, btf_error_t *err)
{
  if (!outdir || !rig) return btf_error_set(err, BTF_EINVAL, "outside: outdir and rig are required");
  if (cls && og_class_index(cls) < 0) return btf_outside_params_class(cls, 0, NULL, err);
  int rc = btf_mkdir_p(outdir, err);
  if (rc) return rc;
  double total = 0, done = 0;
  for (int i = 0; i < OG_N_CLASS; i++)
    if (!cls || !strcmp(cls, og_classes[i]))
      total += (count > 0 ? count : btf_outside_class_default_count(og_classes[i])) *
               (double)btf_rig_n_view(rig);
  btf_progress_t prog;
  btf_progress_begin(&prog, "outside", total);
  for (int i = 0; i < OG_N_CLASS && !rc; i++) {
    const char *c = og_classes[i];
    if (cls && strcmp(cls, c)) continue;
    int n = count > 0 ? count : btf_outside_class_default_count(c);
    for (int k = 0; k < n && !rc; k++) {
      char name[BTF_NAME_MAX], path[4096];
      snprintf(name, sizeof name, "%s-%02d", c, k);
      if (snprintf(path, sizeof path, "%s/%s.btf.d", outdir, name) >= (int)sizeof path) {
        rc = btf_error_set(err, BTF_ERANGE, "outside: output path too long");
        break;
      }
      btf_outside_params_t p;
      rc = btf_outside_params_class(c, btf_outside_sample_seed(c, seed, k), &p, err);
      if (!rc) rc = og_write(path, rig, &p, name, pixel, &prog, &done, err);
    }
  }
  btf_progress_end(&prog);
  return rc;
}
