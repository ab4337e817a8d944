/* cmd-import.c — `btf import`: bring a UTIA/Bonn angle-named image set in
 * as a stored BTF, one view at a time (a paper-size set never has to fit
 * in memory). */
#include "tools/btf-tool.h"

#include <getopt.h>
#include <stdlib.h>

int cmd_import(int argc, char **argv)
{
  const char *src = NULL, *out = NULL;
  int pixel = BTF_PIXEL_FLOAT;
  double noise = 0;
  static const struct option opts[] = {{"utia", required_argument, 0, 'u'},
                                       {"out", required_argument, 0, 'o'},
                                       {"half", no_argument, 0, 'H'},
                                       {"noise-floor", required_argument, 0, 'n'},
                                       {"help", no_argument, 0, 'h'},
                                       {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "u:o:Hn:h", opts, NULL)) != -1) {
    switch (ch) {
    case 'u': src = optarg; break;
    case 'o': out = optarg; break;
    case 'H': pixel = BTF_PIXEL_HALF; break;
    case 'n':
      if (btf_opt_double("--noise-floor", optarg, 1e-30, 1e30, &noise)) return 2;
      break;
    case 'h':
      printf("usage: btf import --utia SRC --out NAME.btf.d [--half] [--noise-floor X]\n"
             "  SRC holds tv{θv}_pv{φv}/tl{θl}_pl{φl}_tv{θv}_pv{φv}.exr (degrees)\n"
             "  --noise-floor X  the capture's noise in the data's units (the camera's\n"
             "                   read noise, a black level's uncertainty): kept in the\n"
             "                   provenance, and the floor btf train and btf project\n"
             "                   weigh this BTF with (docs/data.md)\n");
      return 0;
    default: return 2;
    }
  }
  if (!src || !out) {
    fprintf(stderr, "btf import: --utia SRC and --out DIR are required\n");
    return 2;
  }
  btf_error_t err = {0};
  double t0 = btf_now_s();
  int rc = btf_import_utia(src, out, pixel, &err);
  if (rc) {
    fprintf(stderr, "btf import: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
    return 1;
  }
  fprintf(stderr, "btf import: wrote %s in %.1f s\n", out, btf_now_s() - t0);
  /* what the data holds, into its provenance and onto the terminal: a
   * measured set's flaws must be seen before anything trains on it */
  btf_inspect_t in;
  char *js = NULL;
  rc = btf_inspect_store(out, &in, &err);
  if (!rc && !(js = btf_inspect_json(&in))) rc = btf_error_set(&err, BTF_ENOMEM, "out of memory");
  if (!rc) rc = btf_store_amend_provenance(out, "inspection", js, &err);
  char nf[64];
  snprintf(nf, sizeof nf, "%.9g", noise);
  if (!rc && noise > 0) rc = btf_store_amend_provenance(out, "noise_floor", nf, &err);
  if (!rc) btf_print_inspect(stderr, &in);
  free(js);
  if (rc) {
    fprintf(stderr, "btf import: inspection: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
    return 1;
  }
  return 0;
}
