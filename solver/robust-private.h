/* robust-private.h — the weight model's residual and biweight (robust.c
 * says why), shared by the WLRA/projection (robust.c) and the relative
 * reconstruction (recon.c). Not for other modules. */
#ifndef BTF_ROBUST_PRIVATE_H
#define BTF_ROBUST_PRIVATE_H

#include <math.h>

#define BTF_ROBUST_TUKEY_C 4.685
#define BTF_ROBUST_MAD_SIGMA 1.4826
#define BTF_ROBUST_K_MIN 3.0

/* r = asinh(d / phi) - asinh(max(t, 0) / phi): a log error well above the
 * noise floor phi, an error in units of phi near and below it; a negative
 * prediction counts as 0 (a BTF is not negative). */
static inline double btf_robust__resid(double d, double t, double inv_phi)
{
  return asinh(d * inv_phi) - asinh(t > 0 ? t * inv_phi : 0);
}

/* sqrt of Tukey's biweight of u = r / k: 1 - u^2 inside the cut, 0 outside
 * (the factor on a weight w, whose square multiplies the squared residual) */
static inline double btf_robust__sqrt_biweight(double u)
{
  return fabs(u) < 1 ? 1 - u * u : 0;
}

#endif
