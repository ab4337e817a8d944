/* test-codes.c — S-matrix identities, κ against an independent dgesvd,
 * Sylvester codes against a Hadamard matrix built by Kronecker products,
 * K-limited row and column weights and their DFT-predicted κ, arc codes on
 * a hand-laid dome (known patterns) and on the small rig (arcs checked
 * against rings rebuilt here), errors. */
#include "check.h"
#include "patterns/patterns.h"

#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* κ over min(m,n) singular values by dgesvd (the code uses dgesdd). */
static double kappa_svd(const btf_code_t *c)
{
  int m = c->n_pat, n = c->n_led, k = m < n ? m : n;
  double *a = malloc(sizeof(double) * m * n), *s = malloc(sizeof(double) * k);
  double *sup = malloc(sizeof(double) * k);
  for (int i = 0; i < m * n; i++)
    a[i] = c->P[i];
  int info = LAPACKE_dgesvd(LAPACK_ROW_MAJOR, 'N', 'N', m, n, a, n, s, NULL, 1, NULL, 1, sup);
  double r = info ? -1 : s[0] / s[k - 1];
  free(a), free(s), free(sup);
  return r;
}

/* PᵀP == ((n+1)/4)(I+J) exactly (integers), n the order. */
static int gram_ok(const btf_code_t *c)
{
  int n = c->order, L = c->n_led;
  long q = (n + 1) / 4;
  for (int a = 0; a < L; a++)
    for (int b = 0; b < L; b++) {
      long g = 0;
      for (int i = 0; i < c->n_pat; i++)
        g += (long)c->P[i * L + a] * (long)c->P[i * L + b];
      if (g != (a == b ? 2 * q : q))
        return 0;
    }
  return 1;
}

static void check_square(btf_code_t *c, int n)
{
  CHECK(c->n_pat == n && c->n_led == n && c->order == n);
  CHECK_MSG(gram_ok(c), "%s: SᵀS != ((n+1)/4)(I+J)", c->name);
  for (int i = 0; i < n; i++) {
    int k = 0, kc = 0;
    for (int j = 0; j < n; j++) {
      float v = c->P[i * n + j];
      CHECK(v == 0.0f || v == 1.0f);
      k += v != 0;
      kc += c->P[j * n + i] != 0;
    }
    CHECK_MSG(k == (n + 1) / 2 && kc == (n + 1) / 2, "%s row %d: %d ones", c->name, i, k);
  }
  CHECK(c->k_max == (n + 1) / 2);
  CHECK_NEAR(kappa_svd(c), sqrt(n + 1.0), 1e-9);
  CHECK_NEAR(btf_code_kappa(c), sqrt(n + 1.0), 1e-9);
}

/* 1 if pattern row p of c lights exactly the LEDs in want[0..k) */
static int row_is(const btf_code_t *c, int p, const int *want, int k)
{
  int n = 0;
  for (int j = 0; j < c->n_led; j++) n += c->P[(size_t)p * c->n_led + j] != 0;
  if (n != k) return 0;
  for (int t = 0; t < k; t++)
    if (c->P[(size_t)p * c->n_led + want[t]] != 1.0f) return 0;
  return 1;
}

/* some row of c lights exactly want */
static int has_row(const btf_code_t *c, const int *want, int k)
{
  for (int p = 0; p < c->n_pat; p++)
    if (row_is(c, p, want, k)) return 1;
  return 0;
}

static void dir(double *v, double incl_deg, double az_deg)
{
  double t = incl_deg * M_PI / 180, a = az_deg * M_PI / 180;
  v[0] = sin(t) * cos(a), v[1] = sin(t) * sin(a), v[2] = cos(t);
}

/* Arcs on a hand-laid dome whose patterns are known: LEDs 0-3 a ring at 30
 * degrees (azimuths 0, 90, 180, 270), 4-5 a ring at 60 (0, 180), 6 the
 * zenith. K = 3: the four arcs of ring A; ring B's two LEDs each with the
 * ring-A LED above them (30 degrees away, the zenith is 60); the zenith
 * with the two lowest-indexed of its four equidistant neighbours. Then the
 * small rig: every row K LEDs, no row twice, and each arc (K within its
 * ring) K cyclically consecutive LEDs of one ring, the rings and their
 * azimuth order rebuilt here from the directions. */
static void test_arcs(void)
{
  btf_error_t e;
  btf_code_t c;
  double d[7 * 3];
  dir(d + 0, 30, 0), dir(d + 3, 30, 90), dir(d + 6, 30, 180), dir(d + 9, 30, 270);
  dir(d + 12, 60, 0), dir(d + 15, 60, 180), dir(d + 18, 0, 0);
  btf_rig_t hand;
  memset(&hand, 0, sizeof hand);
  hand.n_led = 7;
  hand.led_dir = d;
  CHECK(btf_code_arc(&hand, 3, &c, &e) == 0);
  CHECK(c.kind == BTF_CODE_ARC && c.n_led == 7 && c.k_max == 3 && !strcmp(c.name, "arc-3/7"));
  CHECK_MSG(c.n_pat == 7, "hand dome: %d patterns, want 7", c.n_pat);
  static const int want[7][3] = {{3, 0, 1}, {0, 1, 2}, {1, 2, 3}, {2, 3, 0},
                                 {4, 5, 0}, {4, 5, 2}, {6, 0, 1}};
  for (int p = 0; p < 7; p++)
    CHECK_MSG(has_row(&c, want[p], 3), "hand dome: no pattern {%d, %d, %d}", want[p][0],
              want[p][1], want[p][2]);
  btf_code_free(&c);
  /* K = 1 is the identity up to row order */
  CHECK(btf_code_arc(&hand, 1, &c, &e) == 0 && c.n_pat == 7);
  for (int p = 0; p < 7; p++) CHECK(has_row(&c, &p, 1));
  btf_code_free(&c);

  btf_rig_t rig;
  CHECK(btf_rig_preset(&rig, "small", &e) == 0);
  int n = rig.n_led;
  int *ring = malloc(sizeof(int) * n), *pos = malloc(sizeof(int) * n), *len = calloc(n, sizeof(int));
  /* ring = index of the first LED with the same inclination to 0.01 degree;
   * pos = rank of the azimuth within the ring */
  for (int i = 0; i < n; i++) {
    double ti = acos(rig.led_dir[3 * i + 2]) * 180 / M_PI;
    ring[i] = i;
    for (int j = 0; j < i; j++)
      if (fabs(acos(rig.led_dir[3 * j + 2]) * 180 / M_PI - ti) < 0.01) {
        ring[i] = ring[j];
        break;
      }
    len[ring[i]]++;
  }
  for (int i = 0; i < n; i++) {
    double ai = atan2(rig.led_dir[3 * i + 1], rig.led_dir[3 * i]);
    pos[i] = 0;
    for (int j = 0; j < n; j++)
      if (ring[j] == ring[i] && atan2(rig.led_dir[3 * j + 1], rig.led_dir[3 * j]) < ai) pos[i]++;
  }
  int Ks[] = {1, 2, 5, 10};
  for (size_t t = 0; t < sizeof Ks / sizeof *Ks; t++) {
    int K = Ks[t];
    CHECK(btf_code_arc(&rig, K, &c, &e) == 0);
    int ok_w = 1, ok_dup = 1, ok_arc = 1, n_arc = 0;
    for (int p = 0; p < c.n_pat; p++) {
      int mem[16], k = 0;
      for (int j = 0; j < n; j++)
        if (c.P[(size_t)p * n + j] != 0) {
          if (k < 16) mem[k] = j;
          k++;
        }
      ok_w &= k == K;
      for (int q = 0; q < p && ok_dup; q++)
        ok_dup = memcmp(c.P + (size_t)p * n, c.P + (size_t)q * n, sizeof(float) * n) != 0;
      if (k != K || len[ring[mem[0]]] < K) continue;
      /* one ring, and the members' positions cover K consecutive slots */
      int L = len[ring[mem[0]]], one = 1;
      char slot[256] = {0};
      for (int a = 0; a < K; a++) {
        one &= ring[mem[a]] == ring[mem[0]];
        slot[pos[mem[a]]] = 1;
      }
      int starts = 0;
      for (int s0 = 0; s0 < L; s0++) starts += slot[s0] && !slot[(s0 + L - 1) % L];
      ok_arc &= one && (K == L ? starts == 0 : starts == 1);
      n_arc++;
    }
    CHECK_MSG(ok_w, "arc K=%d: a pattern does not light K LEDs", K);
    CHECK_MSG(ok_dup, "arc K=%d: a pattern appears twice", K);
    CHECK_MSG(ok_arc && n_arc > 0, "arc K=%d: a pattern is not one ring's consecutive arc", K);
    CHECK(c.n_pat <= n && (K > 1 || c.n_pat == n));
    fprintf(stderr, "arc K=%d n=%d: %d patterns, %d of them arcs of one ring\n", K, n, c.n_pat,
            n_arc);
    btf_code_free(&c);
  }
  CHECK(btf_code_arc(&rig, 0, &c, &e) == BTF_ERANGE);
  CHECK(btf_code_arc(&rig, n + 1, &c, &e) == BTF_ERANGE);
  CHECK(btf_code_arc(NULL, 2, &c, &e) == BTF_EINVAL);
  free(ring), free(pos), free(len);
  btf_rig_free(&rig);
}

/* LEDs lit in each row of c: all equal to k (returns 1) or not. */
static int rows_light(const btf_code_t *c, int k)
{
  for (int p = 0; p < c->n_pat; p++) {
    int n = 0;
    for (int l = 0; l < c->n_led; l++) n += c->P[(size_t)p * c->n_led + l] != 0;
    if (n != k) return 0;
  }
  return 1;
}

/* Codes by name (btf_code_spec_check / btf_code_from_spec), on the small
 * rig's 198 LEDs: each name gives the code its constructor gives, with the
 * properties known for it; bad names are refused naming the spec. */
static void test_specs(void)
{
  btf_error_t e;
  btf_rig_t rig;
  btf_code_t c;
  CHECK(btf_rig_preset(&rig, "small", &e) == 0 && rig.n_led == 198);
  CHECK(btf_code_from_spec("smatrix", &rig, &c, &e) == 0);
  /* QR-199 with one column dropped: (199 + 1) / 2 = 100 LEDs per full row */
  CHECK(c.kind == BTF_CODE_QR && c.order == 199 && c.n_led == 198 && c.k_max == 100);
  btf_code_free(&c);
  CHECK(btf_code_from_spec("identity", &rig, &c, &e) == 0);
  CHECK(c.kind == BTF_CODE_IDENTITY && c.n_pat == 198 && rows_light(&c, 1));
  btf_code_free(&c);
  CHECK(btf_code_from_spec("klimit:5", &rig, &c, &e) == 0);
  CHECK(c.kind == BTF_CODE_KLIMIT && rows_light(&c, 5));
  /* seed 7, the one patterns.h documents, so btf plan and btfd agree */
  btf_code_t c7;
  CHECK(btf_code_klimited(198, 5, 7, &c7, &e) == 0);
  CHECK(c.n_pat == c7.n_pat && !memcmp(c.P, c7.P, sizeof(float) * c.n_pat * 198));
  btf_code_free(&c), btf_code_free(&c7);
  CHECK(btf_code_from_spec("arc:3", &rig, &c, &e) == 0);
  CHECK(c.kind == BTF_CODE_ARC && rows_light(&c, 3));
  btf_code_free(&c);
  CHECK(btf_code_from_spec("klimit:198", &rig, &c, &e) == 0 && rows_light(&c, 198));
  btf_code_free(&c);
  const char *bad[] = {"arc:0", "arc:", "arc:3x", "arc:-2", "klimit:199", "arc:199",
                       "klimit", "smatrixx", "", "Arc:3", "arc: 3", "arc:+3", "arc:99999999999999999999"};
  for (size_t i = 0; i < sizeof bad / sizeof *bad; i++) {
    e.msg[0] = 0;
    CHECK_MSG(btf_code_from_spec(bad[i], &rig, &c, &e) == BTF_EINVAL && c.P == NULL &&
                  strstr(e.msg, bad[i]),
              "'%s': %s", bad[i], e.msg);
    CHECK_MSG(btf_code_spec_check(bad[i], 198, &e) == BTF_EINVAL, "'%s'", bad[i]);
  }
  CHECK(btf_code_from_spec(NULL, &rig, &c, &e) == BTF_EINVAL);
  CHECK(btf_code_from_spec("smatrix", NULL, &c, &e) == BTF_EINVAL);
  /* no rig yet (a config file): only the name, any K >= 1 */
  CHECK(btf_code_spec_check("arc:199", 0, &e) == 0);
  CHECK(btf_code_spec_check("klimit:100000", 0, &e) == 0);
  CHECK(btf_code_spec_check("arc:0", 0, &e) == BTF_EINVAL && strstr(e.msg, ">= 1"));
  btf_rig_free(&rig);
}

int main(void)
{
  btf_error_t e;
  btf_code_t c;
  /* QR S-matrices of prime order ≡ 3 mod 4 */
  int qr[] = {3, 7, 11, 19, 23, 31, 43, 59, 127, 199};
  for (size_t i = 0; i < sizeof qr / sizeof *qr; i++) {
    CHECK(btf_code_qr(qr[i], qr[i], &c, &e) == 0);
    check_square(&c, qr[i]);
    CHECK(c.kind == BTF_CODE_QR);
    /* cyclic: row i is row 0 shifted by i */
    int ok = 1;
    for (int r = 0; r < qr[i]; r++)
      for (int j = 0; j < qr[i]; j++)
        ok &= c.P[r * qr[i] + j] == c.P[(j - r + qr[i]) % qr[i]];
    CHECK(ok);
    btf_code_free(&c);
  }
  /* Sylvester S-matrices against H = [[1,1],[1,-1]]^{⊗k} */
  for (int k = 2; k <= 8; k++) {
    int N = 1 << k, n = N - 1;
    int *H = malloc(sizeof(int) * N * N);
    H[0] = 1;
    for (int s = 1; s < N; s <<= 1)
      for (int i = 0; i < s; i++)
        for (int j = 0; j < s; j++) {
          int h = H[i * N + j];
          H[i * N + j + s] = h;
          H[(i + s) * N + j] = h;
          H[(i + s) * N + j + s] = -h;
        }
    CHECK(btf_code_sylvester(n, n, &c, &e) == 0);
    int ok = 1;
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++)
        ok &= c.P[i * n + j] == (H[(i + 1) * N + j + 1] == -1 ? 1.0f : 0.0f);
    CHECK_MSG(ok, "sylvester %d differs from the Hadamard map", n);
    check_square(&c, n);
    free(H);
    btf_code_free(&c);
  }
  /* 198 LEDs: QR-199 with one column dropped: Gram identity kept,
   * κ = sqrt(199), rows light 99 or 100 LEDs. */
  CHECK(btf_code_smatrix_order(198) == 199);
  CHECK(btf_code_smatrix(198, &c, &e) == 0);
  CHECK(c.kind == BTF_CODE_QR && c.n_pat == 199 && c.n_led == 198 && c.k_max == 100);
  CHECK(gram_ok(&c));
  CHECK_NEAR(kappa_svd(&c), sqrt(199.0), 1e-9);
  {
    int n99 = 0, n100 = 0;
    for (int i = 0; i < 199; i++) {
      int k = 0;
      for (int j = 0; j < 198; j++)
        k += c.P[i * 198 + j] != 0;
      n99 += k == 99;
      n100 += k == 100;
    }
    CHECK(n99 + n100 == 199 && n99 == 100); /* column 198 had 100 ones */
  }
  btf_code_free(&c);
  /* order choice: 24 LEDs -> 27 is not prime, 31 is both: QR; 60 -> 63 (Sylvester)
   * beats the next QR prime 67; 100 -> 103 QR beats 127. */
  CHECK(btf_code_smatrix_order(24) == 31);
  CHECK(btf_code_smatrix_order(60) == 63);
  CHECK(btf_code_smatrix_order(100) == 103);
  CHECK(btf_code_smatrix(60, &c, &e) == 0 && c.kind == BTF_CODE_SYLVESTER && c.order == 63);
  CHECK(gram_ok(&c));
  CHECK_NEAR(kappa_svd(&c), sqrt(61.0), 1e-9);
  btf_code_free(&c);
  /* identity */
  CHECK(btf_code_identity(24, &c, &e) == 0);
  CHECK_NEAR(kappa_svd(&c), 1.0, 1e-12);
  CHECK(c.k_max == 1);
  btf_code_free(&c);
  /* K-limited: exactly K per row and per column; κ equals K / min |DFT| of
   * the first row (computed here independently) and dgesvd's. */
  int Ks[] = {1, 2, 5, 20, 50, 100};
  for (size_t t = 0; t < sizeof Ks / sizeof *Ks; t++) {
    int n = 198, K = Ks[t];
    CHECK(btf_code_klimited(n, K, 7, &c, &e) == 0);
    int ok = 1;
    for (int i = 0; i < n; i++) {
      int k = 0, kc = 0;
      for (int j = 0; j < n; j++) {
        k += c.P[i * n + j] != 0;
        kc += c.P[j * n + i] != 0;
      }
      ok &= k == K && kc == K;
    }
    CHECK_MSG(ok, "K=%d: row or column weight differs", K);
    double mn = INFINITY;
    for (int w = 0; w < n; w++) {
      long double re = 0, im = 0;
      for (int j = 0; j < n; j++)
        if (c.P[j]) {
          re += cosl(2 * M_PI * (long double)w * j / n);
          im += sinl(2 * M_PI * (long double)w * j / n);
        }
      double m = (double)sqrtl(re * re + im * im);
      if (m < mn)
        mn = m;
    }
    double ks = kappa_svd(&c);
    CHECK_NEAR(ks, K / mn, 1e-8);
    CHECK_MSG(ks < 1e3, "K=%d: κ %.3g", K, ks);
    fprintf(stderr, "klimit K=%d n=%d: κ = %.4g\n", K, n, ks);
    btf_code_free(&c);
  }
  /* same seed, same code */
  btf_code_t c2;
  CHECK(btf_code_klimited(50, 7, 3, &c, &e) == 0 && btf_code_klimited(50, 7, 3, &c2, &e) == 0);
  CHECK(memcmp(c.P, c2.P, sizeof(float) * 50 * 50) == 0);
  btf_code_free(&c), btf_code_free(&c2);
  /* errors */
  CHECK(btf_code_qr(197, 190, &c, &e) == BTF_EINVAL && strstr(e.msg, "3 mod 4"));
  CHECK(btf_code_qr(15, 10, &c, &e) == BTF_EINVAL);
  CHECK(btf_code_qr(199, 200, &c, &e) == BTF_ERANGE);
  CHECK(btf_code_sylvester(14, 10, &c, &e) == BTF_EINVAL);
  CHECK(btf_code_klimited(10, 0, 1, &c, &e) == BTF_ERANGE);
  CHECK(btf_code_klimited(10, 11, 1, &c, &e) == BTF_ERANGE);
  CHECK(btf_code_identity(0, &c, &e) == BTF_EINVAL);
  test_arcs();
  test_specs();
  return check_result("codes");
}
