/* robust-private.h — the weight model's residual and biweight (robust.c
 * says why), shared by the WLRA/projection (robust.c) and the relative
 * reconstruction (recon.c). Not for other modules. */
#ifndef BTF_ROBUST_PRIVATE_H
#define BTF_ROBUST_PRIVATE_H

#include <math.h>

#define BTF_ROBUST_TUKEY_C 4.685
#define BTF_ROBUST_MAD_SIGMA 1.4826
#define BTF_ROBUST_K_MIN 3.0
/* the log fit's cut (logmux.c): its residual is ln(y + eps W) - ln(yh +
 * eps W), floored at the basis's eps, so a shadow it misses reads a few
 * units off where asinh's would read less; 5 (a factor 150) keeps those and
 * still rejects a dead pixel (-7), a hot one (9 and up), a camera at a
 * wrong scale (18 at 1e8) */
#define BTF_ROBUST_K_LOG 5.0
/* the first fit of a reconstruction holds out a reading more than e^7
 * (1100x) off the prior's prediction (logmux.c) or its column's median
 * reading (recon.c); the reweighting judges it against that fit */
#define BTF_ROBUST_PRIOR_CUT 7.0
/* ... and a reading below -20 x its floor (recon.c: eps = 1e-3 x the
 * median reading; logmux.c: eps W): a frame's noise reads negative in its
 * dark pixels all the time (tiny, noisy single-LED frames, held out below
 * -eps: log-RMSE 0.126 -> 0.141), a flaw reads far below */
#define BTF_ROBUST_NEG_FLOORS 20.0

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
