/* cmd-info.c — `btf info`: geometry, sizes and provenance of a file. */
#include "tools/btf-tool.h"

#include <string.h>
#include <sys/stat.h>

static void print_rig(const btf_rig_t *r)
{
  printf("rig:        %s: %d LEDs x %d cameras x %d rotations, %d x %d texels\n", r->name,
         r->n_led, r->n_cam, r->n_rot, r->width, r->height);
  printf("matrix:     %d light/view rows x %d texel-channel columns\n", btf_rig_n_lv(r),
         btf_rig_n_tx(r));
  printf("geometry:   fingerprint %016llx\n", (unsigned long long)btf_rig_fingerprint(r));
}

int cmd_info(int argc, char **argv)
{
  if (argc != 2 || !strcmp(argv[1], "--help") || !strcmp(argv[1], "-h")) {
    printf("usage: btf info PATH   (a NAME.btf.d directory or a factorised .exr)\n");
    return argc == 2 ? 0 : 2;
  }
  const char *path = argv[1];
  struct stat st;
  btf_error_t err = {0};
  if (stat(path, &st)) {
    fprintf(stderr, "btf info: %s: not found\n", path);
    return 1;
  }
  if (S_ISDIR(st.st_mode)) {
    btf_store_t *s;
    if (btf_store_open(path, &s, &err)) {
      fprintf(stderr, "btf info: %s\n", err.msg);
      return 1;
    }
    const btf_rig_t *r = btf_store_rig(s);
    printf("stored BTF: %s (%s)\n", btf_store_name(s),
           btf_store_pixel(s) == BTF_PIXEL_HALF ? "HALF" : "FLOAT");
    print_rig(r);
    printf("size:       %.1f MB as float32\n", 4.0 * btf_rig_n_lv(r) * btf_rig_n_tx(r) / 1e6);
    const char *p = btf_store_provenance(s);
    printf("provenance: %s\n", p ? p : "(none)");
    btf_store_discard(s);
    btf_inspect_t in;
    int rc = btf_inspect_store(path, &in, &err);
    if (rc) fprintf(stderr, "btf info: inspection: %s\n", err.msg);
    else btf_print_inspect(stdout, &in);
    return rc ? 1 : 0;
  }
  btf_factor_t f;
  if (btf_factor_read(path, &f, &err)) {
    fprintf(stderr, "btf info: %s\n", err.msg);
    return 1;
  }
  printf("factorised BTF: %s, d = %d, %s\n", path, f.d,
         f.V ? "with coefficients (a result)" : "basis only");
  print_rig(&f.rig);
  printf("sigma:     ");
  for (int k = 0; k < f.d && k < 8; k++) printf(" %.4g", f.sigma[k]);
  printf("%s\n", f.d > 8 ? " ..." : "");
  if (f.meta_json) {
    size_t n = strlen(f.meta_json);
    printf("meta:       %.*s%s\n", n > 600 ? 600 : (int)n, f.meta_json, n > 600 ? " ..." : "");
  }
  btf_factor_free(&f);
  return 0;
}
