/* btf.c — the `btf` command line: entry point and sub-command table.
 *
 * Each sub-command lives in its own cmd-*.c with the signature
 * int cmd_NAME(int argc, char **argv) (argv[0] is the sub-command) and
 * returns a process exit status: 0 success, 1 failure, 2 usage error. */
#include "btf-version.h"
#include "tools/btf-tool.h"

#include <cblas.h>
#include <stdlib.h>
#include <string.h>

static const struct {
  const char *name;
  int (*fn)(int, char **);
  const char *help;
} cmds[] = {
  {"synth", cmd_synth, "synthesise a material database"},
  {"train", cmd_train, "learn a relative-L2 basis from a database"},
  {"project", cmd_project, "project a stored BTF onto a basis and print the error"},
  {"realism", cmd_realism, "leave-one-out realism report of a database, per class"},
  {"import", cmd_import, "import a UTIA/Bonn angle-named image set as a stored BTF"},
  {"eval", cmd_eval, "leave-one-out error against rig time of the acquisition paradigms"},
  {"plan", cmd_plan, "select samples and build the rig schedule with exposures and rig time"},
  {"simulate", cmd_simulate, "render a schedule's merged frames from a stored BTF (camera model)"},
  {"reconstruct", cmd_reconstruct, "reconstruct the factorised BTF from a schedule's frames"},
  {"render", cmd_render, "one tone-mapped picture of a result or stored BTF (PNG)"},
  {"score", cmd_score, "a result against ground truth (a stored BTF), in the DESIGN metrics"},
  {"scan", cmd_scan, "talk to btfd: submit, list, status, wait, pause, resume, stop, abort, result"},
  {"info", cmd_info, "print a stored or factorised BTF's geometry, sizes and provenance"},
};

static void usage(FILE *f)
{
  fprintf(f, "usage: btf COMMAND [OPTIONS]\n\ncommands:\n");
  for (size_t i = 0; i < sizeof cmds / sizeof cmds[0]; i++)
    fprintf(f, "  %-12s %s\n", cmds[i].name, cmds[i].help);
  fprintf(f, "\n`btf COMMAND --help` describes a command's options.\n"
             "Environment: BTF_LOG=debug|info|warn|error, BTF_RIG_DIR (rig .ini files),\n"
             "BTF_PROGRESS=0|1 (progress bars; default: when stderr is a terminal).\n");
}

int main(int argc, char **argv)
{
  /* The two vCPUs share one core's vector units: a second BLAS thread buys
   * nothing for compute-bound kernels and its spinning cost 50% more wall
   * time on a `small` training run (measured: 39.9 s vs 26.8 s for one
   * leather). OPENBLAS_NUM_THREADS still overrides. */
  if (!getenv("OPENBLAS_NUM_THREADS")) openblas_set_num_threads(1);
  const char *lv = getenv("BTF_LOG");
  if (lv && btf_log_level_parse(lv) >= 0)
    btf_log_set_level(NULL, btf_log_level_parse(lv));
  if (argc < 2) {
    usage(stderr);
    return 2;
  }
  if (!strcmp(argv[1], "-h") || !strcmp(argv[1], "--help") || !strcmp(argv[1], "help")) {
    usage(stdout);
    return 0;
  }
  if (!strcmp(argv[1], "--version") || !strcmp(argv[1], "version")) {
    printf("btf %s\n", BTF_VERSION);
    return 0;
  }
  for (size_t i = 0; i < sizeof cmds / sizeof cmds[0]; i++)
    if (!strcmp(argv[1], cmds[i].name))
      return cmds[i].fn(argc - 1, argv + 1);
  fprintf(stderr, "btf: unknown command '%s'\n\n", argv[1]);
  usage(stderr);
  return 2;
}
