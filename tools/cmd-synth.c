/* cmd-synth.c — `btf synth`: render a synthetic material database. */
#include "config/config.h"
#include "sim/sim.h"
#include "tools/btf-tool.h"

#include <getopt.h>
#include <string.h>

int cmd_synth(int argc, char **argv)
{
  const char *preset = "small", *out = NULL, *cls = NULL;
  int count = 0, pixel = BTF_PIXEL_FLOAT;
  uint64_t seed = 1;
  static const struct option opts[] = {
    {"preset", required_argument, 0, 'p'}, {"out", required_argument, 0, 'o'},
    {"class", required_argument, 0, 'c'},  {"count", required_argument, 0, 'n'},
    {"seed", required_argument, 0, 's'},   {"half", no_argument, 0, 'H'},
    {"help", no_argument, 0, 'h'},         {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "p:o:c:n:s:Hh", opts, NULL)) != -1) {
    switch (ch) {
    case 'p': preset = optarg; break;
    case 'o': out = optarg; break;
    case 'c': cls = optarg; break;
    case 'n': if (btf_opt_int("--count", optarg, 1, 10000, &count)) return 2; break;
    case 's': if (btf_opt_u64("--seed", optarg, &seed)) return 2; break;
    case 'H': pixel = BTF_PIXEL_HALF; break;
    case 'h':
      printf("usage: btf synth --preset P --out DIR [--class C] [--count N] [--seed S] [--half]\n"
             "  --preset P   rig preset (tiny, small, paper) or rig .ini path [small]\n"
             "  --class C    one class only (");
      for (int i = 0; i < btf_sim_class_count(); i++)
        printf("%s%s", i ? ", " : "", btf_sim_class_name(i));
      printf("); default: every class\n"
             "  --count N    samples per class [class default]\n"
             "  --seed S     database seed [1]\n"
             "  --half       store HALF instead of FLOAT\n");
      return 0;
    default: return 2;
    }
  }
  if (!out) {
    fprintf(stderr, "btf synth: --out DIR is required\n");
    return 2;
  }
  if (cls) {
    int ok = 0;
    for (int i = 0; i < btf_sim_class_count(); i++)
      ok |= !strcmp(cls, btf_sim_class_name(i));
    if (!ok) {
      fprintf(stderr, "btf synth: unknown class '%s'\n", cls);
      return 2;
    }
  }
  btf_rig_t rig;
  btf_error_t err = {0};
  char where[512];
  if (btf_config_rig_load(preset, &rig, where, sizeof where, &err)) {
    fprintf(stderr, "btf synth: %s\n", err.msg);
    return 1;
  }
  double t0 = btf_now_s();
  int rc = btf_sim_synth_db(out, &rig, cls, count, seed, pixel, &err);
  btf_rig_free(&rig);
  if (rc) {
    fprintf(stderr, "btf synth: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
    return 1;
  }
  fprintf(stderr, "btf synth: wrote %s (rig %s from %s) in %.1f s\n", out, preset, where,
          btf_now_s() - t0);
  return 0;
}
