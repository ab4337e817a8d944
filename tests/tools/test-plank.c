/* test-plank.c — the K rule's pick (btf_plank_pick, tools/plan-k.h): the
 * lowest finite predicted error among the candidates that fit the time
 * budget, or a faster one within 2% of that lowest error. Every expected
 * index below is worked out by hand from the numbers in the case. */
#include "check.h"
#include "tools/plan-k.h"

int main(void)
{
  /* the lowest error is 0 (0.100); 1 is within 2% (0.101 <= 0.102) and
   * faster, so it wins; 2 is faster still but 3% worse */
  double e1[] = {0.100, 0.101, 0.103}, t1[] = {300, 200, 100};
  CHECK(btf_plank_pick(e1, t1, 3, 0) == 1);
  CHECK(btf_plank_pick(e1, t1, 3, -1) == 1); /* budget <= 0: no limit */
  /* the band is 2% of the lowest error, not of the last winner: 2 is
   * within 2% of 1 (0.1035 <= 1.02 * 0.1019) but not of 0 (> 0.102) */
  double e2[] = {0.100, 0.1019, 0.1035}, t2[] = {300, 200, 100};
  CHECK(btf_plank_pick(e2, t2, 3, 0) == 1);
  /* a budget leaves only the candidates that fit, and the band is then
   * taken from the best of those: under 250 s that is 1 (0.101), and 2
   * (0.103 <= 1.02 * 0.101 = 0.10302) is within it and faster */
  CHECK(btf_plank_pick(e1, t1, 3, 250) == 2);
  CHECK(btf_plank_pick(e1, t1, 3, 150) == 2);
  CHECK(btf_plank_pick(e1, t1, 3, 50) == -1);
  /* equal times: the lower error, whatever the order */
  double e3[] = {0.101, 0.100}, t3[] = {100, 100};
  CHECK(btf_plank_pick(e3, t3, 2, 0) == 1);
  /* without the band, the slower, better candidate stays the pick */
  double e4[] = {0.100, 0.110}, t4[] = {300, 100};
  CHECK(btf_plank_pick(e4, t4, 2, 0) == 0);
  /* a NaN or infinite prediction (a failed proxy fit) is never picked,
   * however fast */
  double e5[] = {NAN, 0.2, INFINITY}, t5[] = {10, 20, 5};
  CHECK(btf_plank_pick(e5, t5, 3, 0) == 1);
  double e6[] = {NAN, INFINITY}, t6[] = {10, 20};
  CHECK(btf_plank_pick(e6, t6, 2, 0) == -1);
  CHECK(btf_plank_pick(e1, t1, 0, 0) == -1);
  /* an error of 0 (a proxy fitted exactly): the band is empty, 0 wins */
  double e7[] = {0.0, 1e-12}, t7[] = {300, 100};
  CHECK(btf_plank_pick(e7, t7, 2, 0) == 0);
  return check_result("plank");
}
