/* test-api-config.c — btfd.conf as shipped equals the built-in defaults
 * (so the documented file never drifts from what `btfd` without a file
 * does), listen address parsing, and the loopback rule. */
#include "check.h"
#include "daemon/config.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

int main(int argc, char **argv)
{
  if (argc != 2) return 2;
  btfd_config_t a, b;
  btfd_config_default(&a);
  btfd_config_default(&b);
  btf_error_t err = {0};
  CHECK_MSG(btfd_config_load(&b, argv[1], &err) == 0, "%s", err.msg);
  /* Field by field: the kv pointers differ, their contents must not. */
  CHECK(!strcmp(a.listen_host, b.listen_host) && a.listen_port == b.listen_port);
  CHECK(!strcmp(a.state_dir, b.state_dir) && a.n_tokens == b.n_tokens && b.n_tokens == 0);
  CHECK(!strcmp(a.log_default, b.log_default) && a.n_log == b.n_log);
  CHECK(a.watchdog == b.watchdog && a.max_body_bytes == b.max_body_bytes);
  CHECK(a.http_threads == b.http_threads && a.max_connections == b.max_connections);
  CHECK(a.max_connections_per_ip == b.max_connections_per_ip && a.max_connections_per_ip == 64);
  CHECK(a.batch_grace_s == b.batch_grace_s && a.min_free_mb == b.min_free_mb);
  CHECK(a.rig_kv.n == b.rig_kv.n);
  for (int i = 0; i < a.rig_kv.n && i < b.rig_kv.n; i++)
    CHECK_MSG(!strcmp(a.rig_kv.key[i], b.rig_kv.key[i]) &&
              !strcmp(a.rig_kv.val[i], b.rig_kv.val[i]), "[rig] %s", a.rig_kv.key[i]);
  CHECK(!strcmp(a.preset, b.preset) && !strcmp(a.code, b.code) && a.n_s == b.n_s);
  CHECK(!strcmp(a.cls, b.cls) && !strcmp(a.cls, "auto"));
  CHECK(a.auto_switch == b.auto_switch && a.auto_switch == 0);
  CHECK(a.auto_switch_extend == b.auto_switch_extend && a.auto_probe_steps == b.auto_probe_steps);
  CHECK(a.train_count == b.train_count && a.train_seed == b.train_seed);
  CHECK(a.rank == b.rank && a.dims == b.dims && a.train_iters == b.train_iters);
  CHECK(a.expo.snr_target == b.expo.snr_target && a.expo.low_frac == b.expo.low_frac);
  CHECK(a.expo.max_bracket == b.expo.max_bracket && a.select_time_s == b.select_time_s);
  CHECK(a.expo.meter == b.expo.meter && a.expo.sat_tol == b.expo.sat_tol);
  CHECK(a.select_trials == b.select_trials);
  CHECK(a.early_stop == b.early_stop && a.target_err == b.target_err);
  CHECK(a.plateau_rel == b.plateau_rel && a.plateau_steps == b.plateau_steps);
  CHECK(a.target_log_rmse == b.target_log_rmse && a.stop_gain == b.stop_gain);
  CHECK(a.passes == b.passes);
  CHECK(a.n_auto_exclude == b.n_auto_exclude && a.n_auto_exclude == 1);
  CHECK(btfd_config_auto_excluded(&a, "broad") && btfd_config_auto_excluded(&b, "broad"));
  CHECK(!strcmp(a.fallback, b.fallback) && a.fallback_budget == b.fallback_budget);
  CHECK(a.solver_queue_len == b.solver_queue_len && a.noise_seed == b.noise_seed);
  CHECK(a.final_log == b.final_log && a.log_gamma == b.log_gamma && a.log_rank == b.log_rank);
  /* the built-in values the documentation promises */
  CHECK(!strcmp(a.listen_host, "127.0.0.1") && a.listen_port == 8470);
  CHECK(!strcmp(a.preset, "small") && !strcmp(btf_kv_get(&a.rig_kv, "camera"), "sim"));
  CHECK(a.max_body_bytes == 65536);
  CHECK(a.final_log == 1 && a.log_gamma == 3 && a.log_rank == 8);
  CHECK(a.passes == 1 && a.stop_gain == 0 && a.target_log_rmse == 0);
  CHECK(!strcmp(a.fallback, "arc:5") && a.fallback_budget == 3);

  /* out-of-range early-stop and schedule keys are refused, named */
  static const char *const badkv[] = {"passes = 0", "passes = 9", "passes = 1.5",
                                      "stop_gain = 1", "stop_gain = -0.1", "stop_gain = x",
                                      "fallback = frob", "fallback = arc:0",
                                      "fallback_budget = 0.5", "fallback_budget = 51",
                                      "auto_exclude = Metal", "auto_exclude = ,",
                                      "auto_exclude = a,b,c,d,e,f,g,h,i"};
  for (size_t i = 0; i < sizeof badkv / sizeof badkv[0]; i++) {
    char path[] = "/tmp/btfd-conf-XXXXXX";
    int fd = mkstemp(path);
    FILE *f = fd >= 0 ? fdopen(fd, "w") : NULL;
    CHECK(f != NULL);
    if (!f) continue;
    fprintf(f, "[defaults]\n%s\n", badkv[i]);
    fclose(f);
    btfd_config_t x;
    btfd_config_default(&x);
    char key[16];
    sscanf(badkv[i], "%15s", key);
    CHECK_MSG(btfd_config_load(&x, path, &err) == BTF_EINVAL && strstr(err.msg, key),
              "'%s' accepted or not named: %s", badkv[i], err.msg);
    btfd_config_free(&x);
    unlink(path);
  }

  {
    /* a fallback code is taken as written, none turns it off */
    char path[] = "/tmp/btfd-conf-XXXXXX";
    int fd = mkstemp(path);
    FILE *f = fd >= 0 ? fdopen(fd, "w") : NULL;
    CHECK(f != NULL);
    if (f) {
      fprintf(f, "[defaults]\nfallback = klimit:3\nfallback_budget = 2.5\n");
      fclose(f);
      btfd_config_t x;
      btfd_config_default(&x);
      CHECK(btfd_config_load(&x, path, &err) == 0);
      CHECK(!strcmp(x.fallback, "klimit:3") && x.fallback_budget == 2.5);
      f = fopen(path, "w");
      CHECK(f != NULL);
      if (f) fprintf(f, "[defaults]\nfallback = none\n"), fclose(f);
      CHECK(btfd_config_load(&x, path, &err) == 0 && x.fallback[0] == 0);
      /* auto_exclude: names by comma or space, none empties it */
      f = fopen(path, "w");
      CHECK(f != NULL);
      if (f) fprintf(f, "[defaults]\nauto_exclude = broad, lab-1 metal\n"), fclose(f);
      CHECK(btfd_config_load(&x, path, &err) == 0 && x.n_auto_exclude == 3);
      CHECK(btfd_config_auto_excluded(&x, "broad") && btfd_config_auto_excluded(&x, "lab-1") &&
            btfd_config_auto_excluded(&x, "metal") && !btfd_config_auto_excluded(&x, "fabric"));
      f = fopen(path, "w");
      CHECK(f != NULL);
      if (f) fprintf(f, "[defaults]\nauto_exclude = none\n"), fclose(f);
      CHECK(btfd_config_load(&x, path, &err) == 0 && x.n_auto_exclude == 0);
      btfd_config_free(&x);
      unlink(path);
    }
  }

  btfd_config_t c;
  btfd_config_default(&c);
  CHECK(btfd_config_set_listen(&c, "[::1]:9000", &err) == 0);
  CHECK(!strcmp(c.listen_host, "::1") && c.listen_port == 9000);
  CHECK(btfd_config_is_loopback("::1") && btfd_config_is_loopback("127.1.2.3"));
  CHECK(!btfd_config_is_loopback("0.0.0.0") && !btfd_config_is_loopback("::"));
  CHECK(!btfd_config_is_loopback("10.0.0.1") && !btfd_config_is_loopback("localhost"));
  CHECK(btfd_config_set_listen(&c, ":0", &err) == 0 && !strcmp(c.listen_host, "127.0.0.1"));
  CHECK(btfd_config_set_listen(&c, "127.0.0.1:65536", &err) == BTF_EINVAL);
  CHECK(btfd_config_set_listen(&c, "127.0.0.1", &err) == BTF_EINVAL);
  CHECK(btfd_config_set_listen(&c, "localhost:80", &err) == BTF_EINVAL);
  CHECK(btfd_config_set_listen(&c, "[::1:80", &err) == BTF_EINVAL);
  CHECK(btfd_config_set_listen(&c, "0.0.0.0:8470", &err) == 0);
  snprintf(c.state_dir, sizeof c.state_dir, "/nonexistent");
  CHECK(btfd_config_finish(&c, &err) == BTF_EINVAL && strstr(err.msg, "tokens") != NULL);
  btfd_config_free(&a);
  btfd_config_free(&b);
  btfd_config_free(&c);
  return check_result("api-config");
}
