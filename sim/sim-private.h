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

/* Builds height and attribute maps (material.c). */
int btf_sim__build_maps(btf_sim_material_t *m, btf_error_t *err);
/* Soft visibility in [0, 1] of direction d (unit, d[2] > 0) from grid point pt. */
float btf_sim__vis(const btf_sim_material_t *m, int pt, const double d[3]);
float btf_sim__height_at(const btf_sim_material_t *m, double x_grid, double y_grid);

/* Parallel for over [0, n) with `threads` workers pulling indices in order. */
typedef void (*btf_sim__task_fn)(void *ctx, int i);
void btf_sim__parallel_for(int n, int threads, btf_sim__task_fn fn, void *ctx);
int btf_sim__threads(void);

/* Acquire the tables of rotation rot (computing them if absent); release
 * when done. Returns the slot or NULL on allocation failure. */
btf_sim__slot_t *btf_sim__rot_acquire(btf_sim_material_t *m, int rot);
void btf_sim__rot_release(btf_sim_material_t *m, btf_sim__slot_t *s);

#endif
