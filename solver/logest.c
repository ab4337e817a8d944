/* logest.c — the calibrated estimate of a log fit's log-RMSE from its
 * held-out frame residual (model and measurements in solver.h). */
#include "solver/solver.h"

#include <math.h>
#include <string.h>

double btf_logest_apply(const btf_logest_t *m, double r)
{
  if (!m || !(m->e0 > 0) || !(m->r0 > 0) || !(m->c > 0) || !(m->b > 0) || !isfinite(r) || r < 0)
    return NAN;
  const double b2 = 2 * m->b;
  const double v = m->e0 * m->e0 + m->c * m->c * (pow(r, b2) - pow(m->r0, b2));
  /* below the reference's residual the estimate stays at its error: a
   * smaller residual is no evidence of a better fit than in class */
  return v > m->e0 * m->e0 ? sqrt(v) : m->e0;
}

int btf_logest_fit(double e0, double r0, const double *r, const double *e, int n,
                   btf_logest_t *out, btf_error_t *err)
{
  return btf_logest_fit_anchored(e0, r0, r, e, NULL, NULL, n, out, err);
}

int btf_logest_fit_anchored(double e0, double r0, const double *r, const double *e,
                            const double *e0i, const double *r0i, int n, btf_logest_t *out,
                            btf_error_t *err)
{
  if (!(e0 > 0) || !isfinite(e0) || !(r0 > 0) || !isfinite(r0) || n < 0 || (n && (!r || !e)) ||
      !e0i != !r0i)
    return btf_error_set(err, BTF_EINVAL,
                         "estimate: the reference needs a positive error and residual (%g, %g)",
                         e0, r0);
  const double b = BTF_LOGEST_B, b2 = 2 * b;
  memset(out, 0, sizeof *out);
  double acc = 0;
  int used = 0;
  for (int i = 0; i < n; i++) {
    const double ae = e0i ? e0i[i] : e0, ar = r0i ? r0i[i] : r0;
    /* only a sample plainly worse than its anchor carries the slope: near
     * it the difference of squares is noise (an anchor that is not
     * positive and finite carries nothing) */
    if (!(ae > 0) || !isfinite(ae) || !(ar > 0) || !isfinite(ar) || !isfinite(r[i]) ||
        !isfinite(e[i]) || r[i] < BTF_LOGEST_MIN_SPREAD * ar || e[i] < BTF_LOGEST_MIN_SPREAD * ae)
      continue;
    const double dr = pow(r[i], b2) - pow(ar, b2), de = e[i] * e[i] - ae * ae;
    acc += 0.5 * log(de / dr);
    used++;
  }
  out->e0 = e0, out->r0 = r0, out->b = b;
  out->c = used ? exp(acc / used) : BTF_LOGEST_C0;
  out->n_cal = used;
  return 0;
}

btf_logest_t btf_logest_at(const btf_logest_t *m, int steps)
{
  btf_logest_t o = *m;
  if (m->n_k < 1 || m->n_k > BTF_LOGEST_MAX_K)
    return o;
  int i = 0;
  while (i + 1 < m->n_k && m->k[i + 1] <= steps)
    i++;
  if (steps <= m->k[0] || i + 1 == m->n_k) {
    const int j = steps <= m->k[0] ? 0 : m->n_k - 1;
    o.e0 = m->e0k[j], o.r0 = m->r0k[j];
    return o;
  }
  const double t = (double)(steps - m->k[i]) / (m->k[i + 1] - m->k[i]);
  o.e0 = m->e0k[i] + t * (m->e0k[i + 1] - m->e0k[i]);
  o.r0 = m->r0k[i] + t * (m->r0k[i + 1] - m->r0k[i]);
  return o;
}

const btf_logest_t *btf_logest_pick(const btf_logest_t *def, const btf_logest_t *ext,
                                    int steps, int n_default)
{
  return ext && ext->e0 > 0 && steps > n_default ? ext : def;
}

double btf_logest_final(const btf_logest_t *m, int steps, double r)
{
  const btf_logest_t at = btf_logest_at(m, steps);
  if (!(m->e0 > 0) || !(at.r0 > 0) || !(m->c > 0) || !(m->b > 0) || !isfinite(r) || r < 0)
    return NAN;
  /* the sample's excess over the reference, as the prefix shows it, is
   * what the basis does not explain: more rows of the same patterns leave
   * it (unknown.md's extension table), only the in-class part falls */
  const double b2 = 2 * m->b, x = m->c * m->c * (pow(r, b2) - pow(at.r0, b2));
  return sqrt(m->e0 * m->e0 + (x > 0 ? x : 0));
}

int btf_logest_gain_reached(double est, double full, double g)
{
  return est <= (1 + g) * full; /* false for NaN on either side */
}

int btf_logest_min_steps(int d, int n_cam)
{
  const int r = n_cam > 0 ? (d + n_cam - 1) / n_cam : d;
  return r > 5 ? r : 5;
}
