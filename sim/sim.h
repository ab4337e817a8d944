/* sim.h — the synthetic material BTF database (the one header others include
 * from sim/).
 *
 * Model: a material is a periodic height field (meso-scale relief, lengths in
 * texel widths, tileable over width x height texels) with per-point albedo,
 * normal, tangent, GGX roughness and Fresnel F0. A BTF entry is the radiance
 * a camera pixel (one texel, averaged over ps x ps sub-pixel rays) records
 * under one LED of unit irradiance (measured normal to the light):
 *   L = [f_d + f_s] * max(n.l, 0) * S_light          direct, soft shadow
 *     + rho * rho_mean / pi * (1 - V) * E_nbr * k_ir  one-bounce interreflection
 *     + rho / pi * E_floor                           dome stray light
 * where the pixel ray is cast into the height field (parallax and masking
 * are exact up to the march step), S_light is a soft ray-marched shadow,
 * V the cosine-weighted ambient visibility and E_nbr the direct irradiance
 * averaged over a neighbourhood of about a texel. f_s is anisotropic GGX with
 * height-correlated Smith G2 and Schlick Fresnel, except on a weave's yarns,
 * where it is the fibre R lobe (Marschner's, in Sadeghi's cloth form;
 * btf_sim__fibre_r in sim-private.h) along the yarn's fibres; f_d is Oren-Nayar scaled
 * by (1 - F0). sim/README.md documents the classes and parameter ranges.
 *
 * Invariants: everything is a pure function of (rig, params); params are a
 * pure function of (class, seed) through xoshiro256** (never rand()), so a
 * BTF is bit-identical across runs and thread counts. Every entry is finite
 * and > 0. Shadow tables depend on (rot, led, point) only and are computed
 * once per rotation; the view ray cast depends on (rot, cam) only.
 */
#ifndef BTF_SIM_H
#define BTF_SIM_H

#include "core/core.h"

#include <stdint.h>

/* Classes: "leather", "fabric", "metal", "broad" (index order is stable). */
int btf_sim_class_count(void);
const char *btf_sim_class_name(int i);
/* Samples a database holds by default: leather and broad 12, others 8 (enough to hold one out and still span a class); 0 if unknown. */
int btf_sim_class_default_count(const char *cls);
/* Seed of sample k of class cls in a database with seed db_seed. Depends on
 * (cls, db_seed, k) only, so adding classes never changes other samples. */
uint64_t btf_sim_sample_seed(const char *cls, uint64_t db_seed, int k);

enum btf_sim_relief {
  BTF_SIM_RELIEF_FLAT = 0,     /* z = 0 everywhere (tests, references) */
  BTF_SIM_RELIEF_LEATHER = 1,  /* Worley grain cells, wrinkle octave, pores */
  BTF_SIM_RELIEF_WEAVE = 2,    /* woven threads, plain (variant 0) or 2/2 twill (1) */
  BTF_SIM_RELIEF_HAMMERED = 3, /* overlapping spherical dents */
  BTF_SIM_RELIEF_BRUSHED = 4,  /* hammered dents, then streaks along an integer direction */
  BTF_SIM_RELIEF_PIT = 5       /* flat plane, one cylindrical pit centred on texel (W/2, H/2) (tests) */
};

/* Every parameter of a material. Lengths in texels, angles in degrees,
 * colours linear RGB. btf_sim_params_draw fills it from (class, seed);
 * tests may edit a drawn set and build from it. */
typedef struct btf_sim_params {
  char cls[32];
  uint64_t seed;               /* drives the relief's random lattice too */
  int relief, variant;
  double feature_texel;        /* grain cell / thread pitch / dent cell; pit radius */
  double depth_texel;          /* main relief amplitude; pit depth */
  double crease_frac;          /* leather crease width / cell; weave thread width / pitch */
  double fine_depth_texel;     /* wrinkles / fibre striations / brushing streaks */
  double pore_density;         /* pores per texel^2 (leather) */
  double pore_radius_texel, pore_depth_texel;  /* brushed: radius = streak spacing */
  int dir_a, dir_b;            /* brushing direction (integer, keeps the field periodic) */
  double albedo_rgb[3];        /* diffuse albedo (warp colour for weaves) */
  double albedo2_rgb[3];       /* weft colour / tarnish colour */
  double albedo_var;           /* relative low-frequency mottling */
  double cavity_dark;          /* albedo factor at the deepest point, 1 = none */
  double f0_rgb[3];            /* Fresnel reflectance at normal incidence */
  double alpha_u, alpha_v;     /* GGX roughness along / across the tangent */
  double alpha_var;            /* relative spatial variation of alpha */
  double alpha_cavity;         /* alpha factor at the deepest point */
  double spec_weight;          /* 1 normally; 0 disables the specular lobe */
  double on_sigma_deg;         /* Oren-Nayar roughness; 0 = Lambert */
  double penumbra_deg;         /* half-width of the shadow penumbra (LED size, SSS) */
  double interrefl;            /* scale of the one-bounce term, 0..1 */
  double floor_irr;            /* stray-light irradiance (LED = 1) */
} btf_sim_params_t;

int btf_sim_params_draw(const char *cls, uint64_t seed, btf_sim_params_t *p,
                        btf_error_t *err);

typedef struct btf_sim_material btf_sim_material_t;

/* Builds relief and attribute maps for rig (copied). Shadow tables are
 * computed lazily per rotation (all rotations are kept when they fit in
 * 512 MiB, else the least recently used are dropped). *out owned by caller. */
int btf_sim_material_new(const btf_rig_t *rig, const char *cls, uint64_t seed,
                         btf_sim_material_t **out, btf_error_t *err);
int btf_sim_material_new_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                                btf_sim_material_t **out, btf_error_t *err);
const btf_sim_params_t *btf_sim_material_params(const btf_sim_material_t *m);
/* Renders view (rot, cam) into block (n_led x n_tx floats, rows = LED, as
 * btf_data_view). Thread-safe: several threads may render views of one
 * material. Returns 0, BTF_ERANGE or BTF_ENOMEM (block untouched then). */
int btf_sim_render_view(btf_sim_material_t *m, int rot, int cam, float *block);
/* Parameters and sampling settings as a JSON object text; caller frees. */
char *btf_sim_material_json(const btf_sim_material_t *m);
void btf_sim_material_free(btf_sim_material_t *m);

/* Worker threads for the whole-BTF renderers: 0 = automatic (BTF_SIM_THREADS
 * or the number of online CPUs). Results do not depend on it. */
void btf_sim_set_threads(int n);

/* Whole BTF in memory (tiny/small): allocates *out (btf_data_alloc), names it
 * "{cls}-{seed:016x}" and sets provenance_json. */
int btf_sim_render(const btf_rig_t *rig, const char *cls, uint64_t seed,
                   btf_data_t *out, btf_error_t *err);
int btf_sim_render_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                          btf_data_t *out, btf_error_t *err);

/* Writes outdir/{cls}-{NN}.btf.d for every class (cls NULL) or one, count
 * samples each (<= 0: the class default), streaming view by view through
 * btf_store_* (pixel: BTF_PIXEL_HALF or BTF_PIXEL_FLOAT). Progress on stderr. */
int btf_sim_synth_db(const char *outdir, const btf_rig_t *rig, const char *cls,
                     int count, uint64_t seed, int pixel, btf_error_t *err);


/* ==== rig physics: camera noise and frames ===============================
 * sim/camera.c, sim/frame.c. The deterministic model they sample (the
 * camera's response, brackets, auto exposure, timing) is model/model.h's;
 * docs/rig-model.md derives the numbers. */
#include "model/model.h"

/* Random numbers: xoshiro256** (Blackman & Vigna) seeded through splitmix64.
 * Normal deviates by Box-Muller (both values used in turn); Poisson by
 * sequential inversion for mean < 10 and by Hoermann's PTRS (transformed
 * rejection with squeeze, 1993) above, which is exact, not an approximation.
 * Same seed, same sequence, on every machine. */
typedef struct btf_sim_rng {
  uint64_t s[4];
  double spare;
  int has_spare;
} btf_sim_rng_t;
void btf_sim_rng_seed(btf_sim_rng_t *r, uint64_t seed);
double btf_sim_rng_u01(btf_sim_rng_t *r);       /* [0, 1), 53 bits */
double btf_sim_rng_normal(btf_sim_rng_t *r);
double btf_sim_rng_poisson(btf_sim_rng_t *r, double mean); /* mean >= 0 */

/* One exposure of n pixels: radiance[i] is the true radiance (the sum over
 * lit LEDs of drive x BTF entry, so at full drive the BTF's unit). Writes
 * dn[i] and, if sat is non-NULL, sat[i] = 1 where the well clipped or the
 * DN reached btf_cam_sat_dn. rng NULL: noise-free (the mean electrons,
 * clipped and quantised). Negative or non-finite radiance is BTF_EINVAL. */
int btf_cam_expose(const btf_cam_model_t *c, const float *radiance, size_t n,
                   double exposure_s, btf_sim_rng_t *rng, uint16_t *dn, uint8_t *sat,
                   btf_error_t *err);

/* One sample rendered through the camera: view(s) of rotation rot (cam < 0:
 * every camera) under LED drive levels drive[n_led] in [0, 1] (at most
 * 1 = full drive, the BTF's unit irradiance), for each exposure. Noise of
 * camera c comes from seed mixed with c, so one camera rendered alone gives
 * the same frames as in an all-camera call. Arrays are [cam][exp][n_tx]
 * (raw, sat) and [cam][n_tx] (truth, radiance, variance, flags), cameras in
 * index order (n_cam = 1 when one camera was asked for). rig_time_s: the
 * step's duration without turntable move or homing (LED switch and settle,
 * then the frames; tm NULL: 0), frame_start_s its exposures' start times
 * within it. seed 0 is a seed like any other; noise-free when
 * noise_free is set. Free with btf_sim_frame_free. */
typedef struct btf_sim_frame {
  int n_cam, n_exp;
  size_t n_tx;
  double exposure_s[BTF_CAM_MAX_BRACKET];
  uint16_t *raw;
  uint8_t *sat;
  float *truth;
  float *radiance, *variance;
  uint8_t *flags;
  double rig_time_s;
  double frame_start_s[BTF_CAM_MAX_BRACKET]; /* exposure k starts here, from step start */
} btf_sim_frame_t;
int btf_sim_frame(btf_sim_material_t *m, int rot, int cam, const float *drive, int n_exp,
                  const double *exposures_s, const btf_cam_model_t *cm,
                  const btf_timing_t *tm, uint64_t seed, int noise_free,
                  btf_sim_frame_t *out, btf_error_t *err);
/* The same from a stored BTF: views[c] is camera c's block of rotation rot
 * (n_led x n_tx, as btf_store_read_view gives it; only the cameras asked
 * for are read). Same seed and drive: the same frames as btf_sim_frame of
 * a material whose render gives those blocks. */
int btf_sim_frame_views(const btf_rig_t *rig, const float *const *views, int rot, int cam,
                        const float *drive, int n_exp, const double *exposures_s,
                        const btf_cam_model_t *cm, const btf_timing_t *tm, uint64_t seed,
                        int noise_free, btf_sim_frame_t *out, btf_error_t *err);
void btf_sim_frame_free(btf_sim_frame_t *f);
/* Per-step noise seed of a simulated capture: splitmix64 of (seed, step),
 * so a step's frame does not depend on which other steps were simulated. */
uint64_t btf_sim_step_seed(uint64_t seed, int step);

#endif
