/* codes.c — multiplexing codes P (n_pat x n_led, 0/1, row = pattern).
 *
 * S-matrices (Harwit & Sloane 1979): an S-matrix of order n is n x n, 0/1,
 * with SᵀS = ((n+1)/4)(I + J) and (n+1)/2 ones per row and column. Its
 * singular values are (n+1)/2 (once, the all-ones direction) and
 * sqrt(n+1)/2 (n-1 times), so κ(S) = sqrt(n+1). Two constructions:
 *  - QR: p prime ≡ 3 mod 4; first row the indicator of D = {0} ∪ QR(p), a
 *    cyclic (p, (p+1)/2, (p+1)/4) difference set (the complement of the
 *    non-residues, which are a (p, (p-1)/2, (p-3)/4) difference set since -1
 *    is a non-residue), rows its cyclic shifts: S[i][j] = [ (j-i) mod p ∈ D ].
 *  - Sylvester: H = H_2^{⊗k}, H[i][j] = (-1)^popcount(i&j); drop row and
 *    column 0 and map +1 -> 0, -1 -> 1: S[i][j] = popcount((i+1)&(j+1)) odd.
 * For a rig with fewer LEDs than the order the last columns are dropped (see
 * patterns.h for what that keeps and what it loses).
 *
 * K-limited codes: a circulant of order n_led whose first row lights a
 * K-subset J. Circulants are diagonalised by the DFT, so their singular
 * values are |ĉ(ω)| = |Σ_{j∈J} e^{-2πiωj/n}|, ω = 0..n-1, with the largest
 * K at ω = 0: κ = K / min_ω |ĉ(ω)|, computable exactly without an SVD. J is
 * picked by a seeded random search plus one-element swaps that maximise that
 * minimum (float64 trig tables; n*K flops per evaluation).
 *
 * Precision: codes are exact 0/1 floats; κ is computed in float64.
 */
#include "patterns/patterns.h"

#include <ctype.h>
#include <lapacke.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static int code_alloc(btf_code_t *c, int kind, int n_pat, int n_led, int order,
                      btf_error_t *err)
{
  memset(c, 0, sizeof *c);
  c->P = btf_calloc((size_t)n_pat * n_led, sizeof(float));
  if (!c->P)
    return btf_error_set(err, BTF_ENOMEM, "code: %d x %d patterns", n_pat, n_led);
  c->kind = kind;
  c->n_pat = n_pat;
  c->n_led = n_led;
  c->order = order;
  return 0;
}

static void code_finish(btf_code_t *c)
{
  int km = 0;
  for (int i = 0; i < c->n_pat; i++) {
    int k = 0;
    for (int j = 0; j < c->n_led; j++)
      k += c->P[(size_t)i * c->n_led + j] != 0.0f;
    if (k > km)
      km = k;
  }
  c->k_max = km;
}

void btf_code_free(btf_code_t *c)
{
  if (!c)
    return;
  btf_free(c->P);
  memset(c, 0, sizeof *c);
}

static int is_prime(int n)
{
  if (n < 2)
    return 0;
  for (int q = 2; (long)q * q <= n; q++)
    if (n % q == 0)
      return 0;
  return 1;
}

int btf_code_identity(int n_led, btf_code_t *c, btf_error_t *err)
{
  if (!c || n_led < 1)
    return btf_error_set(err, BTF_EINVAL, "code identity: n_led %d < 1", n_led);
  int rc = code_alloc(c, BTF_CODE_IDENTITY, n_led, n_led, n_led, err);
  if (rc)
    return rc;
  for (int i = 0; i < n_led; i++)
    c->P[(size_t)i * n_led + i] = 1.0f;
  snprintf(c->name, sizeof c->name, "identity-%d", n_led);
  code_finish(c);
  return 0;
}

int btf_code_qr(int p, int n_led, btf_code_t *c, btf_error_t *err)
{
  if (!c)
    return btf_error_set(err, BTF_EINVAL, "code qr: NULL code");
  if (!is_prime(p) || p % 4 != 3)
    return btf_error_set(err, BTF_EINVAL, "code qr: order %d is not a prime ≡ 3 mod 4", p);
  if (n_led < 1 || n_led > p)
    return btf_error_set(err, BTF_ERANGE, "code qr: n_led %d not in 1..%d", n_led, p);
  char *inD = calloc(p, 1);
  if (!inD)
    return btf_error_set(err, BTF_ENOMEM, "code qr: order %d", p);
  inD[0] = 1;
  for (long x = 1; x < p; x++)
    inD[(x * x) % p] = 1;
  int rc = code_alloc(c, BTF_CODE_QR, p, n_led, p, err);
  if (rc) {
    free(inD);
    return rc;
  }
  for (int i = 0; i < p; i++)
    for (int j = 0; j < n_led; j++)
      c->P[(size_t)i * n_led + j] = inD[((j - i) % p + p) % p] ? 1.0f : 0.0f;
  free(inD);
  snprintf(c->name, sizeof c->name, "qr-%d/%d", p, n_led);
  code_finish(c);
  return 0;
}

int btf_code_sylvester(int n, int n_led, btf_code_t *c, btf_error_t *err)
{
  if (!c)
    return btf_error_set(err, BTF_EINVAL, "code sylvester: NULL code");
  if (n < 3 || ((n + 1) & n) != 0)
    return btf_error_set(err, BTF_EINVAL, "code sylvester: order %d is not 2^k-1 (k >= 2)", n);
  if (n_led < 1 || n_led > n)
    return btf_error_set(err, BTF_ERANGE, "code sylvester: n_led %d not in 1..%d", n_led, n);
  int rc = code_alloc(c, BTF_CODE_SYLVESTER, n, n_led, n, err);
  if (rc)
    return rc;
  for (int i = 0; i < n; i++)
    for (int j = 0; j < n_led; j++)
      c->P[(size_t)i * n_led + j] = (__builtin_popcount((unsigned)(i + 1) & (unsigned)(j + 1)) & 1) ? 1.0f : 0.0f;
  snprintf(c->name, sizeof c->name, "sylvester-%d/%d", n, n_led);
  code_finish(c);
  return 0;
}

int btf_code_smatrix_order(int n_led)
{
  if (n_led < 1)
    return 0;
  int q = n_led < 3 ? 3 : n_led;
  int qr = 0, syl = 0;
  for (int p = q; p < (1 << 20); p++)
    if (p % 4 == 3 && is_prime(p)) {
      qr = p;
      break;
    }
  for (int k = 2; k < 21; k++)
    if ((1 << k) - 1 >= q) {
      syl = (1 << k) - 1;
      break;
    }
  if (!qr)
    return syl;
  return qr <= syl || !syl ? qr : syl;
}

int btf_code_smatrix(int n_led, btf_code_t *c, btf_error_t *err)
{
  int n = btf_code_smatrix_order(n_led);
  if (!n)
    return btf_error_set(err, BTF_ERANGE, "code smatrix: no order for n_led %d", n_led);
  if (n % 4 == 3 && is_prime(n))
    return btf_code_qr(n, n_led, c, err);
  return btf_code_sylvester(n, n_led, c, err);
}

/* min over ω of |ĉ(ω)| for the subset J (size K) of Z_n. */
static double circ_min_mod(const int *J, int K, int n, const double *cs, const double *sn)
{
  double mn = INFINITY;
  for (int w = 0; w < n; w++) {
    double re = 0, im = 0;
    for (int t = 0; t < K; t++) {
      int idx = (int)(((long)w * J[t]) % n);
      re += cs[idx];
      im -= sn[idx];
    }
    double m = sqrt(re * re + im * im);
    if (m < mn)
      mn = m;
  }
  return mn;
}

static uint64_t xs64(uint64_t *s)
{
  uint64_t x = *s;
  x ^= x << 13;
  x ^= x >> 7;
  x ^= x << 17;
  return *s = x;
}

int btf_code_klimited(int n_led, int K, uint64_t seed, btf_code_t *c, btf_error_t *err)
{
  if (!c || n_led < 1)
    return btf_error_set(err, BTF_EINVAL, "code klimited: n_led %d < 1", n_led);
  if (K < 1 || K > n_led)
    return btf_error_set(err, BTF_ERANGE, "code klimited: K %d not in 1..%d", K, n_led);
  int n = n_led;
  double *cs = malloc(sizeof(double) * n), *sn = malloc(sizeof(double) * n);
  int *J = malloc(sizeof(int) * n), *best = malloc(sizeof(int) * n);
  char *in = calloc(n, 1);
  if (!cs || !sn || !J || !best || !in) {
    free(cs), free(sn), free(J), free(best), free(in);
    return btf_error_set(err, BTF_ENOMEM, "code klimited: n %d", n);
  }
  for (int i = 0; i < n; i++) {
    cs[i] = cos(2 * M_PI * i / n);
    sn[i] = sin(2 * M_PI * i / n);
  }
  uint64_t rs = seed * 0x9e3779b97f4a7c15ULL + 0x2545f4914f6cdd1dULL;
  if (!rs)
    rs = 1;
  double bestv = -1;
  /* K = n (all on) and K = 1 (identity up to a shift) have one answer. */
  int starts = (K == 1 || K == n) ? 1 : 8;
  /* Evaluation budget: about 4e7 flops. */
  long budget = 40000000L / ((long)n * K + 1) + 50;
  for (int st = 0; st < starts; st++) {
    /* random K-subset (partial Fisher-Yates) */
    int *perm = malloc(sizeof(int) * n);
    if (!perm)
      break;
    for (int i = 0; i < n; i++)
      perm[i] = i;
    for (int i = 0; i < K; i++) {
      int j = i + (int)(xs64(&rs) % (uint64_t)(n - i));
      int t = perm[i];
      perm[i] = perm[j];
      perm[j] = t;
    }
    memset(in, 0, n);
    for (int i = 0; i < K; i++) {
      J[i] = perm[i];
      in[J[i]] = 1;
    }
    free(perm);
    double v = circ_min_mod(J, K, n, cs, sn);
    /* swap hill-climb: replace one member by a non-member if min grows */
    long tries = budget / starts;
    for (long it = 0; it < tries && K < n; it++) {
      int a = (int)(xs64(&rs) % (uint64_t)K);
      int b;
      do
        b = (int)(xs64(&rs) % (uint64_t)n);
      while (in[b]);
      int old = J[a];
      J[a] = b;
      double v2 = circ_min_mod(J, K, n, cs, sn);
      if (v2 > v) {
        in[old] = 0;
        in[b] = 1;
        v = v2;
      } else {
        J[a] = old;
      }
    }
    if (v > bestv) {
      bestv = v;
      memcpy(best, J, sizeof(int) * K);
    }
  }
  free(cs), free(sn), free(J), free(in);
  int rc = code_alloc(c, BTF_CODE_KLIMIT, n, n, n, err);
  if (rc) {
    free(best);
    return rc;
  }
  for (int i = 0; i < n; i++)
    for (int t = 0; t < K; t++)
      c->P[(size_t)i * n + (best[t] + i) % n] = 1.0f;
  free(best);
  snprintf(c->name, sizeof c->name, "klimit-%d/%d", K, n);
  code_finish(c);
  return 0;
}

/* Arcs (patterns.h). Why: a circulant K-limited code lights LEDs spread
 * over the dome, so a pattern's sum is as bright as its brightest member and
 * the log fit learns little about the others: the dark tail, where the
 * log-RMSE is lost, goes unmeasured. Azimuthal neighbours at one inclination
 * share the foreshortening and the shadowing, the terms that make an entry
 * dark, so their values stay close and the sum informs every member. A
 * compact blob of nearest LEDs mixes inclinations and so hides a grazing LED
 * under its brighter neighbour from the next ring up.
 * At `small` arc-5 beat single LEDs in both errors at 63% of their rig
 * time, within 2x the log projection's log-RMSE, which no spread-out code
 * reached (docs/perf/patterns.md, "arcs"). */
#define ARC_RING_TOL (BTF_RIG_RING_TOL_DEG * M_PI / 180)

typedef struct arc_led {
  double incl, azim;
  int led;
} arc_led_t;

/* by inclination (rings are then runs), and by azimuth within a ring; both
 * strict orders, so qsort sees a consistent comparison even where a rig
 * file's inclinations scatter within the tolerance */
static int incl_cmp(const void *a, const void *b)
{
  const arc_led_t *x = a, *y = b;
  if (x->incl != y->incl) return x->incl < y->incl ? -1 : 1;
  return (x->led > y->led) - (x->led < y->led);
}

static int azim_cmp(const void *a, const void *b)
{
  const arc_led_t *x = a, *y = b;
  if (x->azim != y->azim) return x->azim < y->azim ? -1 : 1;
  return (x->led > y->led) - (x->led < y->led);
}

static int int_cmp(const void *a, const void *b)
{
  int x = *(const int *)a, y = *(const int *)b;
  return (x > y) - (x < y);
}

int btf_code_arc(const btf_rig_t *rig, int K, btf_code_t *c, btf_error_t *err)
{
  if (!rig || !c || rig->n_led < 1 || !rig->led_dir)
    return btf_error_set(err, BTF_EINVAL, "code arc: no rig");
  int n = rig->n_led;
  if (K < 1 || K > n)
    return btf_error_set(err, BTF_ERANGE, "code arc: K %d not in 1..%d", K, n);
  arc_led_t *o = malloc(sizeof(arc_led_t) * n);
  int *ring = malloc(sizeof(int) * n), *sets = malloc(sizeof(int) * (size_t)n * K);
  double *dot = malloc(sizeof(double) * n);
  char *in = malloc(n);
  if (!o || !ring || !sets || !dot || !in) {
    free(o), free(ring), free(sets), free(dot), free(in);
    return btf_error_set(err, BTF_ENOMEM, "code arc: n %d", n);
  }
  for (int i = 0; i < n; i++) {
    const double *v = rig->led_dir + 3 * i;
    o[i].incl = btf_rig_led_incl(rig, i);
    o[i].azim = atan2(v[1], v[0]);
    o[i].led = i;
  }
  qsort(o, n, sizeof *o, incl_cmp);
  /* rings: runs of o within ARC_RING_TOL of the run's first inclination,
   * each then ordered by azimuth */
  for (int i = 0, r0 = 0; i <= n; i++) {
    if (i == n || o[i].incl - o[r0].incl > ARC_RING_TOL) {
      qsort(o + r0, i - r0, sizeof *o, azim_cmp);
      r0 = i;
    }
    if (i < n) ring[i] = r0;
  }
  int n_pat = 0;
  for (int i = 0; i < n; i++) {
    int r0 = ring[i], r1 = i;
    while (r1 + 1 < n && ring[r1 + 1] == r0) r1++;
    int len = r1 - r0 + 1, t = 0;
    int *set = sets + (size_t)n_pat * K;
    memset(in, 0, n);
    /* the arc from LED o[i] onwards in azimuth, wrapping within the ring */
    for (; t < K && t < len; t++) {
      set[t] = o[r0 + (i - r0 + t) % len].led;
      in[set[t]] = 1;
    }
    /* a ring shorter than K: the nearest LEDs outside it (by angle to o[i])
     * keep every pattern at exactly K */
    if (t < K) {
      const double *a = rig->led_dir + 3 * o[i].led;
      for (int j = 0; j < n; j++) {
        const double *b = rig->led_dir + 3 * j;
        dot[j] = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
      }
      for (; t < K; t++) {
        int best = -1;
        for (int j = 0; j < n; j++)
          if (!in[j] && (best < 0 || dot[j] > dot[best])) best = j;
        set[t] = best;
        in[best] = 1;
      }
    }
    qsort(set, K, sizeof(int), int_cmp);
    int dup = 0;
    for (int p = 0; p < n_pat && !dup; p++)
      dup = !memcmp(sets + (size_t)p * K, set, sizeof(int) * K);
    n_pat += !dup;
  }
  free(o), free(ring), free(dot), free(in);
  int rc = code_alloc(c, BTF_CODE_ARC, n_pat, n, n, err);
  if (!rc) {
    for (int p = 0; p < n_pat; p++)
      for (int t = 0; t < K; t++) c->P[(size_t)p * n + sets[(size_t)p * K + t]] = 1.0f;
    snprintf(c->name, sizeof c->name, "arc-%d/%d", K, n);
    code_finish(c);
  }
  free(sets);
  return rc;
}

double btf_code_kappa(const btf_code_t *c)
{
  if (!c || !c->P || c->n_pat < 1 || c->n_led < 1)
    return NAN;
  int m = c->n_pat, n = c->n_led, k = m < n ? m : n;
  double *a = malloc(sizeof(double) * (size_t)m * n), *s = malloc(sizeof(double) * k);
  if (!a || !s) {
    free(a), free(s);
    return NAN;
  }
  for (size_t i = 0; i < (size_t)m * n; i++)
    a[i] = c->P[i];
  lapack_int info = LAPACKE_dgesdd(LAPACK_ROW_MAJOR, 'N', m, n, a, n, s, NULL, m, NULL, n);
  double kap = info ? NAN : (s[k - 1] > 0 ? s[0] / s[k - 1] : INFINITY);
  free(a), free(s);
  return kap;
}

/* K of "NAME:K" when spec starts with prefix "NAME:": 1..n_led (no upper
 * bound when n_led <= 0), or 0 after setting err; -1 when spec has another
 * prefix. */
static int spec_k(const char *spec, const char *prefix, int n_led, btf_error_t *err)
{
  size_t n = strlen(prefix);
  if (strncmp(spec, prefix, n)) return -1;
  char *end;
  /* digits only: strtol alone would take " 3" and "+3" */
  long k = isdigit((unsigned char)spec[n]) ? strtol(spec + n, &end, 10) : 0;
  long hi = n_led > 0 ? n_led : INT_MAX;
  if (!k || *end || k > hi) {
    if (n_led > 0)
      btf_error_set(err, BTF_EINVAL, "code '%s': K must be a whole number in 1..%d", spec,
                    n_led);
    else
      btf_error_set(err, BTF_EINVAL, "code '%s': K must be a whole number >= 1", spec);
    return 0;
  }
  return (int)k;
}

enum { SPEC_SMATRIX, SPEC_IDENTITY, SPEC_KLIMIT, SPEC_ARC };

/* The K of a valid spec (0 for smatrix and identity) and its SPEC_ kind, or
 * -1 after setting err. */
static int spec_parse(const char *spec, int n_led, int *kind, btf_error_t *err)
{
  if (!spec) return btf_error_set(err, BTF_EINVAL, "code: no name"), -1;
  if (!strcmp(spec, "smatrix")) return *kind = SPEC_SMATRIX, 0;
  if (!strcmp(spec, "identity")) return *kind = SPEC_IDENTITY, 0;
  int k;
  if ((k = spec_k(spec, "klimit:", n_led, err)) >= 0) return *kind = SPEC_KLIMIT, k ? k : -1;
  if ((k = spec_k(spec, "arc:", n_led, err)) >= 0) return *kind = SPEC_ARC, k ? k : -1;
  btf_error_set(err, BTF_EINVAL,
                "code '%s' unknown (smatrix, identity, klimit:K or arc:K)", spec);
  return -1;
}

int btf_code_spec_check(const char *spec, int n_led, btf_error_t *err)
{
  int kind;
  return spec_parse(spec, n_led, &kind, err) < 0 ? BTF_EINVAL : 0;
}

int btf_code_from_spec(const char *spec, const btf_rig_t *rig, btf_code_t *c, btf_error_t *err)
{
  memset(c, 0, sizeof *c);
  if (!rig) return btf_error_set(err, BTF_EINVAL, "code: no rig");
  int kind, k = spec_parse(spec, rig->n_led, &kind, err);
  if (k < 0) return BTF_EINVAL;
  switch (kind) {
  case SPEC_IDENTITY: return btf_code_identity(rig->n_led, c, err);
  case SPEC_KLIMIT: return btf_code_klimited(rig->n_led, k, 7, c, err);
  case SPEC_ARC: return btf_code_arc(rig, k, c, err);
  default: return btf_code_smatrix(rig->n_led, c, err);
  }
}
