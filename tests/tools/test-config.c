/* test-config.c — the shipped rig files equal the built-in presets, and bad
 * rig files are refused with the file and line named. */
#include "check.h"
#include "config/config.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static const char *write_tmp(const char *text)
{
  static char path[256];
  const char *t = getenv("TMPDIR");
  snprintf(path, sizeof path, "%s/btf-rig-XXXXXX.ini", t ? t : "/tmp");
  int fd = mkstemps(path, 4);
  if (fd < 0) return NULL;
  if (write(fd, text, strlen(text)) < 0) path[0] = 0;
  close(fd);
  return path;
}

int main(int argc, char **argv)
{
  const char *dir = argc > 1 ? argv[1] : "config/rigs";
  const char *names[] = {"tiny", "small", "paper"};
  for (int i = 0; i < 3; i++) {
    char path[512];
    snprintf(path, sizeof path, "%s/%s.ini", dir, names[i]);
    btf_rig_t a, b;
    btf_error_t err = {0};
    int rc = btf_config_rig_load(path, &a, NULL, 0, &err);
    CHECK_MSG(rc == 0, "%s: %s", path, err.msg);
    CHECK(btf_rig_preset(&b, names[i], NULL) == 0);
    if (rc) continue;
    CHECK_MSG(btf_rig_equal(&a, &b), "%s differs from the built-in preset", path);
    CHECK(a.rank_c == b.rank_c && a.dims_d == b.dims_d);
    CHECK(!strcmp(a.name, names[i]));
    btf_rig_free(&a);
    btf_rig_free(&b);
  }
  /* The presets' documented sizes (DESIGN §6). */
  btf_rig_t s;
  CHECK(btf_config_rig_load("small", &s, NULL, 0, NULL) == 0);
  CHECK(s.n_led == 198 && s.n_cam == 11 && s.n_rot == 12 && s.width == 16 && s.rank_c == 32 &&
        s.dims_d == 128);
  btf_rig_free(&s);

  struct { const char *text, *needle; } bad[] = {
    {"[rig]\nleds = 12x\n", ":2: leds = '12x'"},
    {"[rig]\nname = tiny\ncolour = red\n", ":3: unknown key 'colour'"},
    {"[camera]\nleds = 3\n", ":2: unknown section [camera]"},
    {"[rig]\ncamera_max_inclination_deg = 95\n", "camera_max_inclination_deg"},
    {"[rig]\nleds = 0\n", "leds = '0'"},
    {"[rig\n", "syntax error"},
  };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    const char *p = write_tmp(bad[i].text);
    btf_rig_t r;
    btf_error_t err = {0};
    CHECK(p && *p);
    int rc = btf_config_rig_load(p, &r, NULL, 0, &err);
    CHECK_MSG(rc < 0, "bad rig file %zu accepted", i);
    CHECK_MSG(strstr(err.msg, bad[i].needle) != NULL, "message '%s' lacks '%s'", err.msg,
              bad[i].needle);
    if (rc == 0) btf_rig_free(&r);
    unlink(p);
  }
  /* A partial file for a preset keeps the preset's other values. */
  const char *p = write_tmp("[rig]\nname = small\nwidth = 4\n");
  btf_rig_t r;
  CHECK(btf_config_rig_load(p, &r, NULL, 0, NULL) == 0);
  CHECK(r.width == 4 && r.height == 16 && r.n_led == 198);
  btf_rig_free(&r);
  unlink(p);
  /* An unknown preset name is an error, not a silent default. */
  btf_error_t err = {0};
  CHECK(btf_config_rig_load("nonesuch", &r, NULL, 0, &err) == BTF_ENOTFOUND);
  return check_result("test-config");
}
