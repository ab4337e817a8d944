/* select.c — k-th smallest and median of float arrays, in place.
 * One quickselect for every module (metrics, training floors, the log
 * basis, camera percentiles), so a fix to it reaches them all. */
#include "core.h"

#include <math.h>
#include <stdlib.h>

/* k-th smallest (0-based) of a[0..n), reordering a. Hoare partition with a
 * median-of-three pivot: equal keys split evenly, so runs of identical
 * values (zeros in dark BTF rows) stay O(n). */
float btf_kth_f(float *a, size_t n, size_t k)
{
  size_t lo = 0, hi = n - 1;
  while (hi > lo + 1) {
    size_t mid = lo + (hi - lo) / 2;
    float t;
#define SWAP(i, j) (t = a[i], a[i] = a[j], a[j] = t)
    SWAP(mid, lo + 1);
    if (a[lo] > a[hi]) SWAP(lo, hi);
    if (a[lo + 1] > a[hi]) SWAP(lo + 1, hi);
    if (a[lo] > a[lo + 1]) SWAP(lo, lo + 1);
    /* now a[lo] <= a[lo+1] = pivot <= a[hi]: both ends are sentinels */
    size_t i = lo + 1, j = hi;
    float pivot = a[lo + 1];
    for (;;) {
      do i++; while (a[i] < pivot);
      do j--; while (a[j] > pivot);
      if (j < i) break;
      SWAP(i, j);
    }
    a[lo + 1] = a[j];
    a[j] = pivot;
    if (j >= k) hi = j - 1;
    if (j <= k) lo = i;
#undef SWAP
  }
  if (hi == lo + 1 && a[hi] < a[lo]) {
    float t = a[lo];
    a[lo] = a[hi];
    a[hi] = t;
  }
  return a[k];
}

/* Median of a[0..n) (all finite), reordering a. */
double btf_median_inplace_f(float *a, size_t n)
{
  if (n == 0) return NAN;
  size_t k = n / 2;
  double hi = btf_kth_f(a, n, k);
  if (n % 2) return hi;
  /* After selection a[0..k) <= a[k]: the lower middle is their maximum. */
  float lo = a[0];
  for (size_t i = 1; i < k; i++)
    if (a[i] > lo) lo = a[i];
  return 0.5 * ((double)lo + hi);
}

double btf_median_f(const float *x, size_t n)
{
  if (!x || n == 0) return NAN;
  float *a = malloc(n * sizeof *a);
  if (!a) return NAN;
  size_t m = 0;
  for (size_t i = 0; i < n; i++)
    if (isfinite(x[i])) a[m++] = x[i];
  double med = btf_median_inplace_f(a, m);
  free(a);
  return med;
}
