/* sim-private.h — internals shared by the sim/ sources: the material object, the
 * deterministic random sources and the periodic noise primitives.
 *
 * Points: the height field and every attribute map live on one grid of
 * hw x hh = (ss*width) x (ss*height) points; point (X, Y) sits at texel
 * coordinate ((X + 0.5) / ss, (Y + 0.5) / ss). The grid wraps (the material
 * tiles), so every lookup takes indices modulo hw, hh.
 */
#ifndef BTF_SIM_PRIVATE_H
#define BTF_SIM_PRIVATE_H

#include "sim/sim.h"

#include <math.h>
#include <pthread.h>
#include <stdint.h>

/* ---- random: splitmix64 for seeding and hashing, xoshiro256** for draws */
static inline uint64_t btf_sim__splitmix(uint64_t *s)
{
  uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}
static inline uint64_t btf_sim__mix(uint64_t x)
{
  return btf_sim__splitmix(&x);
}
/* Stateless hash of a lattice point and a stream id, uniform in [0, 1). */
static inline double btf_sim__hash01(uint64_t seed, int64_t i, int64_t j, uint64_t stream)
{
  uint64_t h = btf_sim__mix(seed ^ btf_sim__mix((uint64_t)i * 0x9E3779B97F4A7C15ULL ^
                                                btf_sim__mix((uint64_t)j + 0x632BE59BD9B4E019ULL * stream)));
  return (h >> 11) * 0x1.0p-53;
}

/* xoshiro256** on a bare state, seeded through splitmix64: the one
 * generator behind the material draws and the camera noise. */
void btf_sim__xoshiro_seed(uint64_t s[4], uint64_t seed);
double btf_sim__xoshiro_u01(uint64_t s[4]);
typedef struct btf_sim__rng { uint64_t s[4]; } btf_sim__rng_t;
static inline void btf_sim__rng_seed(btf_sim__rng_t *r, uint64_t seed)
{
  btf_sim__xoshiro_seed(r->s, seed);
}
static inline double btf_sim__rng_u01(btf_sim__rng_t *r) { return btf_sim__xoshiro_u01(r->s); }
static inline double btf_sim__rng_uni(btf_sim__rng_t *r, double a, double b)
{
  return a + (b - a) * btf_sim__rng_u01(r);
}
uint64_t btf_sim__fnv(const char *s);

/* ---- per-rotation tables ------------------------------------------------ */
typedef struct btf_sim__slot {
  int rot;          /* -1: empty */
  int ready;        /* 0 while being computed */
  int users;
  uint64_t last_use;
  float *shadow;    /* [n_led][n_pt] soft light visibility in [0, 1] */
  float *e_nbr;     /* [n_led][n_pt] neighbourhood-mean direct irradiance */
} btf_sim__slot_t;

struct btf_sim_material {
  btf_rig_t rig;
  btf_sim_params_t p;
  int ss, ps;                  /* grid points / pixel rays per texel axis */
  int hw, hh, n_pt;
  float *height;               /* [n_pt] texel units */
  float h_min, h_max, h_ref;   /* h_ref: the rectification plane (mean height) */
  float *nrm, *tng;            /* [n_pt][3] unit normal, unit tangent (alpha_u axis) */
  float *alb, *f0;             /* [n_pt][3] */
  float *au, *av;              /* [n_pt] GGX alpha along / across the tangent */
  /* Weaves only (NULL / 0 otherwise): fraction of the point covered by
   * yarn (1 on a yarn, 0 on the holder), whose fibres run along tng and
   * reflect through btf_sim__fibre_r with these per-sample constants. */
  float *fib;                  /* [n_pt] */
  float fib_eta, fib_beta_rad;
  float *vis;                  /* [n_pt] cosine-weighted ambient visibility */
  float *horizon;              /* [n_az][n_pt] horizon tangent per azimuth bin */
  int n_az;
  float alb_mean[3];
  float tan_penumbra;
  int blur_r;                  /* E_nbr box radius, grid points */

  pthread_mutex_t lock;
  pthread_cond_t cond;
  btf_sim__slot_t *slots;
  int n_slots;
  uint64_t use_clock;
};

/* ---- fibre specular reflection (weaves) -----------------------------------
 * The R lobe of a smooth dielectric cylinder (Marschner et al. 2003; the
 * cloth form of Sadeghi et al. 2013): light reflected at the fibre surface
 * leaves on the cone theta_r = -theta_i around the fibre axis t, spread in
 * inclination by the fibre's longitudinal roughness and in azimuth phi by
 * the circular section:
 *   S_R = M(theta_i + theta_r) * F(eta, xi) * cos(phi/2) / 4 / cos^2(theta_d)
 * with sin(theta) = d.t, theta_d = (theta_r - theta_i)/2, phi the azimuth
 * between l and v around t, xi the incidence angle on the fibre surface
 * (cos xi = cos(theta_d) cos(phi/2)), F the unpolarised Fresnel factor and
 * M a unit Gaussian of standard deviation beta in theta_i + theta_r (which
 * is 2 theta_h: Marschner's g(beta_h; theta_h) with beta_h = beta / 2,
 * halved, because g in theta_h integrates to 2 over theta_r and would
 * reflect twice the light a mirror cylinder intercepts). cos(phi/2)/4 is
 * |2 dphi/dh|^-1 for the mirror path, so the azimuthal part integrates to
 * the mean of F over the fibre width and  int S_R cos(theta_r) dw_r <= 1.
 *
 * As a surface BRDF: fibres lying side by side in the tangent plane (t
 * perpendicular to n) cover it; a fibre presents cos(theta_i) of its width
 * to the light, the layer only n.l of it per unit area, and the same for
 * the view, so with the projected-area shadowing (n.l)/cos(theta_i) and
 * masking (n.v)/cos(theta_r) (Sadeghi's max(cos phi, 0) terms) the BRDF
 * is S_R itself, and its directional albedo int_H S_R (n.v) dw_v is at most
 * the fibre's (n.v <= cos theta_r), so at most 1 (tests/sim/test-fibre.c
 * integrates it). Light and view in the local frame (t, b, n): (lt, lb, ln),
 * (vt, vb, vn), unit vectors. cos^2(theta_d) is held above cos^2(84 deg)
 * (the rig's most grazing mirror pair, light 82 deg and camera 75 deg from
 * the normal, has theta_d = 78.5 deg): the cone's Jacobian 1/cos^2 diverges
 * as l and v both run along the fibre, where its projected width and so
 * its energy vanish. Returns 0 outside 5 beta of the cone, and 0 for
 * non-finite input. */
/* Longitudinal roughness of a sample from u in [0, 1): 4-10 deg. */
#define BTF_SIM_FIBRE_BETA_DEG(u) (4.0 + 6.0 * (u))
#define BTF_SIM_FIBRE_CD2_MIN 0.010926f  /* cos^2(84 deg) */
static inline float btf_sim__fresnel_diel(float eta, float c)
{
  /* Unpolarised Fresnel reflectance from outside (c = cos incidence). */
  float g2 = eta * eta - 1 + c * c;
  if (!(g2 > 0)) return 1;
  float g = sqrtf(g2), a = (g - c) / (g + c), b = (c * (g + c) - 1) / (c * (g - c) + 1);
  return 0.5f * a * a * (1 + b * b);
}
static inline float btf_sim__fibre_r(float eta, float beta_rad, float lt, float lb, float ln,
                                     float vt, float vb, float vn)
{
  float ci2 = 1 - lt * lt, cr2 = 1 - vt * vt;
  if (!(ci2 > 0) || !(cr2 > 0)) return 0;
  float ci = sqrtf(ci2), cr = sqrtf(cr2);
  float s = lt * cr + ci * vt, c = ci * cr - lt * vt;  /* sin, cos of theta_i + theta_r */
  float cut = 5 * beta_rad;
  if (!(c > 0) || fabsf(s) > (cut < 1.5f ? sinf(cut) : 1)) return 0;
  float x = asinf(s) / beta_rad;
  float M = expf(-0.5f * x * x) / (beta_rad * 2.5066283f);
  float cd2r = 0.5f * (1 + ci * cr + lt * vt), cd2 = cd2r;
  if (cd2 < BTF_SIM_FIBRE_CD2_MIN) cd2 = BTF_SIM_FIBRE_CD2_MIN;
  float pp = ci * cr, cphi = pp > 1e-6f ? (lb * vb + ln * vn) / pp : 1;
  cphi = cphi < -1 ? -1 : cphi > 1 ? 1 : cphi;
  float ch = sqrtf(0.5f * (1 + cphi));
  float F = btf_sim__fresnel_diel(eta, sqrtf(cd2r > 0 ? cd2r : 0) * ch);
  return M * F * ch * 0.25f / cd2;
}

/* Builds height and attribute maps (material.c). */
int btf_sim__build_maps(btf_sim_material_t *m, btf_error_t *err);
/* Soft visibility in [0, 1] of direction d (unit, d[2] > 0) from grid point pt. */
float btf_sim__vis(const btf_sim_material_t *m, int pt, const double d[3]);
float btf_sim__height_at(const btf_sim_material_t *m, double x_grid, double y_grid);

/* The thread count for sim's parallel work (core.h btf_parallel_for):
 * btf_sim_set_threads, else BTF_SIM_THREADS, else the online CPUs (1..64). */
int btf_sim__threads(void);

/* Acquire the tables of rotation rot (computing them if absent); release
 * when done. Returns the slot or NULL on allocation failure. */
btf_sim__slot_t *btf_sim__rot_acquire(btf_sim_material_t *m, int rot);
void btf_sim__rot_release(btf_sim_material_t *m, btf_sim__slot_t *s);

#endif
