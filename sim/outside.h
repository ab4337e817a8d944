/* outside.h — a second, independent material generator: the samples a lab
 * brings in from outside, which the synthetic database never saw.
 *
 * Model (sim/outside.c; sim/README.md "The outside generator"): a periodic
 * height field of Gaussian pebbles, saturated into plateaus by a tanh cap,
 * plus a fractal value-noise wrinkle, on a grid of 4 points per texel.
 * A BTF entry is the radiance a camera pixel (ps x ps rays cast into the
 * height field) records under one LED of unit irradiance:
 *   L = ambient + mean over the pixel's rays of  f(l, v) * max(n.l, 0) * S
 *   f = rho / pi + k_s * F(v.h) D(h) G(l, v) / (4 (n.l)(n.v))
 * with D the isotropic Beckmann distribution (RMS slope m, widened per ray
 * by the spread of normals in its footprint), G the V-cavity masking of
 * Torrance-Sparrow / Cook-Torrance, F the exact unpolarised Fresnel factor
 * of a dielectric whose normal reflectance is f0, and S the HARD binary
 * visibility of the LED: the hit is lit iff it lies at or above the shadow
 * height that a march through the height field toward the LED gives there
 * (a point LED; with led_radius_deg > 0 the rays of a pixel aim at
 * different points of the LED's disk, so shadows get a penumbra as wide
 * as the disk). ambient is a constant, neutral radiance (dome stray light
 * and camera veiling glare), so every entry is >= (float)ambient.
 *
 * It shares no code with sim/material.c or sim/render.c: its own relief,
 * BRDF family, shadowing, hash and random numbers. Everything is a pure
 * function of (rig, params), params of (class, seed): bit-identical across
 * runs and thread counts. Entries are finite and >= (float)ambient > 0.
 */
#ifndef BTF_SIM_OUTSIDE_H
#define BTF_SIM_OUTSIDE_H

#include "core/core.h"

#include <stdint.h>

enum btf_outside_relief {
  BTF_OUTSIDE_RELIEF_PEBBLES = 0, /* capped Gaussian pebbles + fractal wrinkles */
  BTF_OUTSIDE_RELIEF_FLAT = 1,    /* z = 0 (tests) */
  BTF_OUTSIDE_RELIEF_COLUMN = 2   /* flat plane, one flat-topped cylinder (tests) */
};

/* Every parameter of an outside sample. Lengths in texel widths, angles in
 * degrees, colours linear RGB, radiance per unit LED irradiance. Tests may
 * edit a preset and render from it. */
typedef struct btf_outside_params {
  char cls[32];               /* "outside-a", ..., or "outside" (drawn) */
  uint64_t seed;              /* drives the pebbles, wrinkles and mottling */
  int relief;                 /* enum btf_outside_relief */
  /* pebbles */
  double pebble_density;      /* pebbles per texel^2 */
  double pebble_sigma_texel;  /* mean Gaussian radius; each one 0.6-1.4 times it */
  double pebble_height_texel; /* mean amplitude; each one 0.5-1.5 times it */
  double cap_texel;           /* tanh saturation height: overlapping pebbles merge into plateaus */
  double wrinkle_texel;       /* fractal noise amplitude (2 octaves) */
  double wrinkle_cell_texel;  /* its first octave's lattice spacing */
  /* column (tests): centre, radius, height */
  double column_x, column_y, column_r, column_h;
  /* reflectance */
  double albedo_rgb[3];       /* Lambertian rho */
  double albedo_var;          /* relative mottling (noise), 0 = uniform */
  double cavity_dark;         /* rho factor at the lowest point, 1 = none */
  double f0;                  /* Fresnel reflectance at normal incidence (0: no specular) */
  double spec_rgb[3];         /* k_s: 1 for a clear finish, < 1 a tinted (metallised) one */
  double beckmann_m;          /* RMS microfacet slope: 0.01 mirror-like .. 0.5 matte */
  double led_radius_deg;      /* angular radius of the LED's disk; 0 = point, hard shadows */
  double ambient;             /* constant radiance floor (> 0) */
} btf_outside_params_t;

/* Classes, index order stable: "outside-a" (glossy tan, soft-ish shadows),
 * "outside-b" (dark grey, hard shadows), "outside-bright" (highlights about
 * 100x the leather database's brightest entry), "outside-dark" (outside-b a
 * hundred times darker), "outside" (drawn at random, btf_outside_params_draw). */
int btf_outside_class_count(void);
const char *btf_outside_class_name(int i);
/* Samples a class writes by default: 1 for a named preset, 8 for "outside". */
int btf_outside_class_default_count(const char *cls);
/* Seed of sample k of class cls in a set seeded set_seed (depends on those
 * only). 0 for an unknown class. */
uint64_t btf_outside_sample_seed(const char *cls, uint64_t set_seed, int k);

/* Fills p for class cls: a named preset (seed moves only the relief and
 * mottling) or, for "outside", a draw from the documented ranges.
 * BTF_ENOTFOUND for an unknown class. */
int btf_outside_params_class(const char *cls, uint64_t seed, btf_outside_params_t *p,
                             btf_error_t *err);
/* The "outside" draw (sim/README.md has the table): gloss m log-uniform
 * 0.003 (mirror-like) to 0.5 (matte); albedo value log-uniform 0.015 (near
 * black) to 0.75 (pale) with a random hue; f0 0.03-0.07, or 1 in 8 a tinted
 * metallised finish 0.5-0.9; pebbles 0.6-1.5 texels, 0.2-1.5 times as tall,
 * merged into plateaus or kept apart; hard or 1-5 degree soft shadows. */
int btf_outside_params_draw(uint64_t seed, btf_outside_params_t *p, btf_error_t *err);
/* 0 if usable, else BTF_EINVAL naming the field. */
int btf_outside_params_check(const btf_outside_params_t *p, btf_error_t *err);
/* {"generator": "outside", "params": {...}, "sampling": {...}} for rig
 * (the provenance of a stored sample); caller frees. NULL on ENOMEM. */
char *btf_outside_params_json(const btf_outside_params_t *p, const btf_rig_t *rig);

/* The BRDF in the local frame (n = +z), l and v unit vectors: writes f[3]
 * (1/sr), 0 where l.z <= 0 or v.z <= 0. Reciprocal to the last bit:
 * f(l, v) == f(v, l). */
void btf_outside_brdf(const btf_outside_params_t *p, const double l[3], const double v[3],
                      double f[3]);
/* Beckmann D(cos theta_h; m) = exp(-tan^2 / m^2) / (pi m^2 cos^4); its
 * integral of D cos theta_h over the hemisphere is 1. */
double btf_outside_beckmann(double cos_h, double m);

/* A built sample: height and attribute grids for rig (copied). Read-only
 * once built, so any number of threads may render views of it. */
typedef struct btf_outside btf_outside_t;
int btf_outside_new(const btf_rig_t *rig, const btf_outside_params_t *p, btf_outside_t **out,
                    btf_error_t *err);
void btf_outside_free(btf_outside_t *o);
const btf_outside_params_t *btf_outside_get_params(const btf_outside_t *o);
/* Renders view (rot, cam) into block (n_led x n_tx floats, rows = LED, as
 * btf_data_view). The shadow maps of a rotation serve all its cameras, so
 * for whole rotations btf_outside_render_rotation is n_cam times cheaper
 * in shadow work; both give the same bytes. Returns 0, BTF_ERANGE or
 * BTF_ENOMEM (blocks untouched then, or partly written). Uses the worker
 * threads below. */
int btf_outside_render_view(const btf_outside_t *o, int rot, int cam, float *block);
/* Every camera of rotation rot: blocks[cam] for cam < n_cam. */
int btf_outside_render_rotation(const btf_outside_t *o, int rot, float *const *blocks);

/* Worker threads of the whole-BTF calls: 0 = automatic (BTF_SIM_THREADS or
 * the online CPUs). The bytes do not depend on it. */
void btf_outside_set_threads(int n);

/* Whole BTF in memory: allocates *out (btf_data_alloc), names it
 * "{cls}-{seed:016x}" and sets provenance_json. */
int btf_outside_render(const btf_rig_t *rig, const btf_outside_params_t *p, btf_data_t *out,
                       btf_error_t *err);
/* Streams one sample into the stored BTF dir (btf.json last), view by view. */
int btf_outside_write(const char *dir, const btf_rig_t *rig, const btf_outside_params_t *p,
                      const char *name, int pixel, btf_error_t *err);
/* Writes outdir/{cls}-{NN}.btf.d, count samples (<= 0: the class default)
 * of class cls, or of every class when cls is NULL. Progress on stderr. */
int btf_outside_synth(const char *outdir, const btf_rig_t *rig, const char *cls, int count,
                      uint64_t seed, int pixel, btf_error_t *err);

#endif
