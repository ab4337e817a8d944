/* cmd-synth.c — `btf synth`: render a synthetic material database, or
 * samples of the outside generator that the database never saw. */
#include "config/config.h"
#include "sim/outside.h"
#include "sim/sim.h"
#include "tools/btf-tool.h"

#include <getopt.h>
#include <string.h>

/* The generators `--generator` picks from; their writers share one
 * signature (outdir, rig, class or NULL, count, seed, pixel, err). */
typedef struct synth_gen {
  const char *name, *about;
  int (*class_count)(void);
  const char *(*class_name)(int);
  int (*synth)(const char *outdir, const btf_rig_t *rig, const char *cls, int count,
               uint64_t seed, int pixel, btf_error_t *err);
} synth_gen_t;

static const synth_gen_t synth_gens[] = {
  {"sim", "the synthetic database (default; count: leather and broad 12, others 8)",
   btf_sim_class_count, btf_sim_class_name, btf_sim_synth_db},
  {"outside", "samples from outside the database (count: 1 per preset, 8 drawn)",
   btf_outside_class_count, btf_outside_class_name, btf_outside_synth},
};

int cmd_synth(int argc, char **argv)
{
  const char *preset = "small", *out = NULL, *cls = NULL;
  const synth_gen_t *gen = &synth_gens[0];
  int count = 0, pixel = BTF_PIXEL_FLOAT;
  uint64_t seed = 1;
  static const struct option opts[] = {
    {"preset", required_argument, 0, 'p'}, {"out", required_argument, 0, 'o'},
    {"class", required_argument, 0, 'c'},  {"count", required_argument, 0, 'n'},
    {"seed", required_argument, 0, 's'},   {"half", no_argument, 0, 'H'},
    {"generator", required_argument, 0, 'g'},
    {"help", no_argument, 0, 'h'},         {0, 0, 0, 0}};
  const int n_gen = (int)(sizeof synth_gens / sizeof *synth_gens);
  int ch;
  while ((ch = getopt_long(argc, argv, "p:o:c:n:s:g:Hh", opts, NULL)) != -1) {
    switch (ch) {
    case 'g':
      gen = NULL;
      for (int i = 0; i < n_gen; i++)
        if (!strcmp(optarg, synth_gens[i].name)) gen = &synth_gens[i];
      if (!gen) {
        fprintf(stderr, "btf synth: unknown generator '%s' (sim, outside)\n", optarg);
        return 2;
      }
      break;
    case 'p': preset = optarg; break;
    case 'o': out = optarg; break;
    case 'c': cls = optarg; break;
    case 'n': if (btf_opt_int("--count", optarg, 1, 10000, &count)) return 2; break;
    case 's': if (btf_opt_u64("--seed", optarg, &seed)) return 2; break;
    case 'H': pixel = BTF_PIXEL_HALF; break;
    case 'h':
      printf("usage: btf synth [--generator G] --preset P --out DIR [--class C] [--count N]\n"
             "                 [--seed S] [--half]\n"
             "  --generator G  what renders the samples [sim]:\n");
      for (int g = 0; g < n_gen; g++) {
        printf("      %-8s %s;\n               classes ", synth_gens[g].name, synth_gens[g].about);
        for (int i = 0; i < synth_gens[g].class_count(); i++)
          printf("%s%s", i ? ", " : "", synth_gens[g].class_name(i));
        printf("\n");
      }
      printf("  --preset P     rig preset (tiny, small, paper) or rig .ini path [small]\n"
             "  --class C      one class of the generator only; default: every class\n"
             "  --count N      samples per class [class default]\n"
             "  --seed S       database seed [1]\n"
             "  --half         store HALF instead of FLOAT\n"
             "Writes DIR/{class}-{NN}.btf.d, each a stored BTF with its parameters as provenance.\n");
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
    for (int i = 0; i < gen->class_count(); i++)
      ok |= !strcmp(cls, gen->class_name(i));
    if (!ok) {
      fprintf(stderr, "btf synth: unknown class '%s' for generator %s\n", cls, gen->name);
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
  int rc = gen->synth(out, &rig, cls, count, seed, pixel, &err);
  btf_rig_free(&rig);
  if (rc) {
    fprintf(stderr, "btf synth: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
    return 1;
  }
  fprintf(stderr, "btf synth: wrote %s (generator %s, rig %s from %s) in %.1f s\n", out,
          gen->name, preset, where, btf_now_s() - t0);
  return 0;
}
