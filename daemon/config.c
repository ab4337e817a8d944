/* config.c — btfd.conf (see config.h for the model).
 *
 * The table below is the single list of keys: the parser, the range checks
 * and (by a test) the shipped btfd.conf agree with it. [rig] is open-ended
 * by design, since its backends own their keys, but only under a known
 * backend's prefix ("sim.", "modbus.", ...), so a typo in a role name or a
 * prefix is still caught here and not silently ignored. */
#include "daemon/config.h"
#include "btf-version.h"
#include "patterns/patterns.h"

#include <arpa/inet.h>
#include <errno.h>
#include <ini.h>
#include <math.h>
#include <pwd.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

const char *const btfd_builtin_classes[] = {"leather", "fabric", "metal", "broad", NULL};

int btfd_config_class_known(const btfd_config_t *c, const char *name)
{
  (void)c; /* a lab's own classes will be the config's too */
  for (int i = 0; name && btfd_builtin_classes[i]; i++)
    if (!strcmp(name, btfd_builtin_classes[i])) return 1;
  return 0;
}

int btfd_class_name_valid(const char *s)
{
  size_t n = strlen(s);
  if (n < 1 || n > 31 || !(s[0] >= 'a' && s[0] <= 'z')) return 0;
  for (size_t i = 0; i < n; i++)
    if (!((s[i] >= 'a' && s[i] <= 'z') || (s[i] >= '0' && s[i] <= '9') || s[i] == '_' ||
          s[i] == '-'))
      return 0;
  return 1;
}

int btfd_config_auto_excluded(const btfd_config_t *c, const char *name)
{
  for (int i = 0; i < c->n_auto_exclude; i++)
    if (!strcmp(c->auto_exclude[i], name)) return 1;
  return 0;
}

void btfd_config_default(btfd_config_t *c)
{
  memset(c, 0, sizeof *c);
  snprintf(c->listen_host, sizeof c->listen_host, "127.0.0.1");
  c->listen_port = 8470;
  snprintf(c->log_default, sizeof c->log_default, "info");
  c->watchdog = 1;
  c->max_body_bytes = 64 * 1024;
  c->http_threads = 2;
  c->max_connections = 256;
  c->max_connections_per_ip = 64;
  c->header_timeout_s = 10;
  c->batch_grace_s = 300;
  c->min_free_mb = 256;
  snprintf(c->preset, sizeof c->preset, "small");
  snprintf(c->code, sizeof c->code, "smatrix");
  snprintf(c->cls, sizeof c->cls, "auto");
  /* broad is compared only where a lab asks: at tiny its log basis read
   * held-out broad samples worse than leather's, and took a leather from
   * it (docs/classes.md "The broad class") */
  snprintf(c->auto_exclude[0], sizeof c->auto_exclude[0], "broad");
  c->n_auto_exclude = 1;
  c->auto_switch = 0;
  c->auto_probe_steps = 0;
  c->n_s = 0;
  c->train_count = 8;
  c->train_seed = 1;
  c->train_iters = 15;
  c->expo = btf_expo_opts_default();
  c->select_time_s = 60;
  c->select_trials = 2000;
  c->early_stop = 0;
  c->target_err = 0.02;
  c->target_log_rmse = 0;
  c->stop_gain = 0;
  c->passes = 1;
  snprintf(c->fallback, sizeof c->fallback, "arc:5"); /* docs/quality.md, fallback.md */
  c->fallback_budget = 3;
  c->plateau_rel = 0;
  c->plateau_steps = 4;
  c->solver_queue_len = 8;
  c->noise_seed = 1;
  c->final_log = 1;
  c->log_gamma = 3;
  c->log_rank = 8;
  btf_kv_set(&c->rig_kv, "light", "sim");
  btf_kv_set(&c->rig_kv, "camera", "sim");
  btf_kv_set(&c->rig_kv, "stage", "sim");
  btf_kv_set(&c->rig_kv, "trigger", "none");
}

void btfd_config_free(btfd_config_t *c) { btf_kv_free(&c->rig_kv); }

typedef struct {
  btfd_config_t *c;
  btf_error_t *err;
  int rc;
} ctx_t;

static int p_bool(const char *v, int *out)
{
  if (!strcmp(v, "1") || !strcmp(v, "yes") || !strcmp(v, "true") || !strcmp(v, "on"))
    *out = 1;
  else if (!strcmp(v, "0") || !strcmp(v, "no") || !strcmp(v, "false") || !strcmp(v, "off"))
    *out = 0;
  else
    return -1;
  return 0;
}

int btfd_config_is_loopback(const char *host)
{
  struct in_addr a4;
  struct in6_addr a6;
  if (inet_pton(AF_INET, host, &a4) == 1) return (ntohl(a4.s_addr) >> 24) == 127;
  if (inet_pton(AF_INET6, host, &a6) == 1) return IN6_IS_ADDR_LOOPBACK(&a6);
  return 0;
}

int btfd_config_set_listen(btfd_config_t *c, const char *spec, btf_error_t *err)
{
  char host[64];
  const char *colon;
  if (spec[0] == '[') {
    const char *rb = strchr(spec, ']');
    if (!rb || rb[1] != ':' || rb - spec - 1 >= (long)sizeof host)
      return btf_error_set(err, BTF_EINVAL, "listen '%s': expected [ADDR]:PORT", spec);
    snprintf(host, sizeof host, "%.*s", (int)(rb - spec - 1), spec + 1);
    colon = rb + 1;
  } else {
    colon = strrchr(spec, ':');
    if (!colon || colon - spec >= (long)sizeof host)
      return btf_error_set(err, BTF_EINVAL, "listen '%s': expected HOST:PORT", spec);
    snprintf(host, sizeof host, "%.*s", (int)(colon - spec), spec);
    if (!host[0]) snprintf(host, sizeof host, "127.0.0.1");
  }
  int port;
  if (btf_parse_int(colon + 1, 0, 65535, &port))
    return btf_error_set(err, BTF_EINVAL, "listen '%s': port must be 0..65535", spec);
  struct in_addr a4;
  struct in6_addr a6;
  if (inet_pton(AF_INET, host, &a4) != 1 && inet_pton(AF_INET6, host, &a6) != 1)
    return btf_error_set(err, BTF_EINVAL, "listen '%s': '%s' is not a numeric IP address",
                         spec, host);
  snprintf(c->listen_host, sizeof c->listen_host, "%s", host);
  c->listen_port = port;
  return 0;
}

/* Tokens: comma or space separated; each 16..127 printable characters, so a
 * short guessable token is refused at load time rather than in production. */
static int set_tokens(btfd_config_t *c, const char *v, btf_error_t *err)
{
  c->n_tokens = 0;
  const char *p = v;
  while (*p) {
    while (*p == ',' || *p == ' ' || *p == '\t') p++;
    if (!*p) break;
    const char *e = p;
    while (*e && *e != ',' && *e != ' ' && *e != '\t') e++;
    size_t n = (size_t)(e - p);
    if (c->n_tokens == BTFD_MAX_TOKENS)
      return btf_error_set(err, BTF_EINVAL, "tokens: at most %d", BTFD_MAX_TOKENS);
    if (n < 16 || n >= sizeof c->tokens[0])
      return btf_error_set(err, BTF_EINVAL, "tokens: each token must be 16..%zu characters",
                           sizeof c->tokens[0] - 1);
    for (size_t i = 0; i < n; i++)
      if (p[i] < 0x21 || p[i] > 0x7e)
        return btf_error_set(err, BTF_EINVAL, "tokens: printable ASCII only");
    memcpy(c->tokens[c->n_tokens], p, n);
    c->tokens[c->n_tokens][n] = 0;
    c->n_tokens++;
    p = e;
  }
  return 0;
}

static const char *const rig_prefixes[] = {"sim.", "modbus.", "aravis.", "gpio.", "usb.",
                                           "fault.", NULL};

/* A text value into a fixed buffer: one that does not fit is refused, never cut. */
static int set_text(char *dst, size_t n, const char *key, const char *val, btf_error_t *err)
{
  if (strlen(val) >= n)
    return btf_error_set(err, BTF_EINVAL, "%s must be at most %zu characters", key, n - 1);
  snprintf(dst, n, "%s", val);
  return 0;
}

static int on_daemon(ctx_t *x, const char *key, const char *val)
{
  btfd_config_t *c = x->c;
  btf_error_t *err = x->err;
  if (!strcmp(key, "listen")) return btfd_config_set_listen(c, val, err);
  /* empty: the default location, resolved in finish */
  if (!strcmp(key, "state_dir")) return set_text(c->state_dir, sizeof c->state_dir, key, val, err);
  if (!strcmp(key, "console_dir"))
    return set_text(c->console_dir, sizeof c->console_dir, key, val, err);
  if (!strcmp(key, "tokens")) return set_tokens(c, val, err);
  if (!strcmp(key, "log_level") || !strncmp(key, "log_level.", 10)) {
    if (btf_log_level_parse(val) < 0)
      return btf_error_set(err, BTF_EINVAL, "%s = '%s': expected error, warn, info or debug",
                           key, val);
    if (!key[9]) {
      snprintf(c->log_default, sizeof c->log_default, "%s", val);
      return 0;
    }
    const char *sub = key + 10;
    if (!*sub || strlen(sub) >= sizeof c->log_subsys[0])
      return btf_error_set(err, BTF_EINVAL, "%s: bad subsystem name", key);
    if (c->n_log == BTFD_MAX_LOG)
      return btf_error_set(err, BTF_EINVAL, "at most %d log_level.* keys", BTFD_MAX_LOG);
    snprintf(c->log_subsys[c->n_log], sizeof c->log_subsys[0], "%s", sub);
    snprintf(c->log_level[c->n_log], sizeof c->log_level[0], "%s", val);
    c->n_log++;
    return 0;
  }
  if (!strcmp(key, "watchdog")) {
    if (p_bool(val, &c->watchdog))
      return btf_error_set(err, BTF_EINVAL, "watchdog = '%s': expected yes or no", val);
    return 0;
  }
  int kib;
  if (!strcmp(key, "max_body_kib")) {
    if (btf_parse_int(val, 1, 16384, &kib))
      return btf_error_set(err, BTF_EINVAL, "max_body_kib = '%s': expected 1..16384", val);
    c->max_body_bytes = (size_t)kib * 1024;
    return 0;
  }
  if (!strcmp(key, "http_threads")) {
    if (btf_parse_int(val, 1, 64, &c->http_threads))
      return btf_error_set(err, BTF_EINVAL, "http_threads = '%s': expected 1..64", val);
    return 0;
  }
  if (!strcmp(key, "max_connections")) {
    if (btf_parse_int(val, 8, 100000, &c->max_connections))
      return btf_error_set(err, BTF_EINVAL, "max_connections = '%s': expected 8..100000", val);
    return 0;
  }
  if (!strcmp(key, "max_connections_per_ip")) {
    if (btf_parse_int(val, 1, 100000, &c->max_connections_per_ip))
      return btf_error_set(err, BTF_EINVAL, "max_connections_per_ip = '%s': expected 1..100000",
                           val);
    return 0;
  }
  if (!strcmp(key, "header_timeout_s")) {
    if (btf_parse_double(val, 0, 3600, &c->header_timeout_s))
      return btf_error_set(err, BTF_EINVAL, "header_timeout_s = '%s': expected 0..3600", val);
    return 0;
  }
  if (!strcmp(key, "min_free_mb")) {
    if (btf_parse_double(val, 0, 1e9, &c->min_free_mb))
      return btf_error_set(err, BTF_EINVAL, "min_free_mb = '%s': expected 0..1e9", val);
    return 0;
  }
  if (!strcmp(key, "batch_grace_s")) {
    if (btf_parse_double(val, 0, 1e7, &c->batch_grace_s))
      return btf_error_set(err, BTF_EINVAL, "batch_grace_s = '%s': expected 0..1e7", val);
    return 0;
  }
  return btf_error_set(err, BTF_EINVAL, "unknown key '%s' in [daemon]", key);
}

static int on_rig(ctx_t *x, const char *key, const char *val)
{
  static const char *const roles[] = {"light", "camera", "stage", "trigger", "fault", NULL};
  int ok = 0;
  for (int i = 0; roles[i]; i++)
    if (!strcmp(key, roles[i])) ok = 1;
  for (int i = 0; rig_prefixes[i]; i++)
    if (!strncmp(key, rig_prefixes[i], strlen(rig_prefixes[i])) &&
        key[strlen(rig_prefixes[i])])
      ok = 1;
  if (!ok)
    return btf_error_set(x->err, BTF_EINVAL,
                         "unknown key '%s' in [rig] (roles: light camera stage trigger "
                         "fault; backend keys: sim.* modbus.* aravis.* gpio.* usb.*)",
                         key);
  if (!*val) return btf_error_set(x->err, BTF_EINVAL, "[rig] %s: empty value", key);
  return btf_kv_set(&x->c->rig_kv, key, val);
}

static int on_defaults(ctx_t *x, const char *key, const char *val)
{
  btfd_config_t *c = x->c;
  btf_error_t *err = x->err;
  if (!strcmp(key, "preset")) {
    if (!*val || strlen(val) >= sizeof c->preset)
      return btf_error_set(err, BTF_EINVAL, "preset must be 1..%zu characters",
                           sizeof c->preset - 1);
    snprintf(c->preset, sizeof c->preset, "%s", val);
    return 0;
  }
  if (!strcmp(key, "code")) {
    /* the name alone: K against the rig's LED count is checked when the
     * defaults are built (the preset may come later in the file) */
    int rc = btf_code_spec_check(val, 0, err);
    if (rc) return rc;
    if (strlen(val) >= sizeof c->code)
      return btf_error_set(err, BTF_EINVAL, "code = '%s': longer than %zu characters", val,
                           sizeof c->code - 1);
    snprintf(c->code, sizeof c->code, "%s", val);
    return 0;
  }
  if (!strcmp(key, "fallback")) {
    if (!strcmp(val, "none")) {
      c->fallback[0] = 0;
      return 0;
    }
    btf_error_t e = {0};
    if (btf_code_spec_check(val, 0, &e))
      return btf_error_set(err, BTF_EINVAL, "fallback = '%s': %s (or none)", val, e.msg);
    if (strlen(val) >= sizeof c->fallback)
      return btf_error_set(err, BTF_EINVAL, "fallback = '%s': longer than %zu characters", val,
                           sizeof c->fallback - 1);
    snprintf(c->fallback, sizeof c->fallback, "%s", val);
    return 0;
  }
  if (!strcmp(key, "class")) {
    if (strcmp(val, "auto") && !btfd_config_class_known(c, val))
      return btf_error_set(err, BTF_EINVAL, "class = '%s': expected auto or one of %s", val,
                           BTFD_BUILTIN_CLASSES);
    snprintf(c->cls, sizeof c->cls, "%s", val);
    return 0;
  }
  if (!strcmp(key, "auto_switch") || !strcmp(key, "auto_switch_extend")) {
    if (p_bool(val, !strcmp(key, "auto_switch") ? &c->auto_switch : &c->auto_switch_extend))
      return btf_error_set(err, BTF_EINVAL, "%s = '%s': expected yes or no", key, val);
    return 0;
  }
  if (!strcmp(key, "auto_exclude")) {
    c->n_auto_exclude = 0;
    if (!strcmp(val, "none")) return 0;
    char buf[512];
    if (strlen(val) >= sizeof buf)
      return btf_error_set(err, BTF_EINVAL, "auto_exclude: longer than %zu characters",
                           sizeof buf - 1);
    snprintf(buf, sizeof buf, "%s", val);
    char *save = NULL;
    for (char *t = strtok_r(buf, ", \t", &save); t; t = strtok_r(NULL, ", \t", &save)) {
      /* a lab's class may be registered after the config is read, so
       * only the name's form is checked here */
      if (!btfd_class_name_valid(t))
        return btf_error_set(err, BTF_EINVAL, "auto_exclude: '%s' is not a class name (1-31 "
                             "of a-z 0-9 _ -, starting with a letter)", t);
      if (c->n_auto_exclude == 8)
        return btf_error_set(err, BTF_EINVAL, "auto_exclude: at most 8 classes");
      snprintf(c->auto_exclude[c->n_auto_exclude++], sizeof c->auto_exclude[0], "%s", t);
    }
    if (!c->n_auto_exclude)
      return btf_error_set(err, BTF_EINVAL, "auto_exclude: empty (none, or class names)");
    return 0;
  }
  if (!strcmp(key, "auto_probe_steps")) {
    if (btf_parse_int(val, 0, 100000, &c->auto_probe_steps))
      return btf_error_set(err, BTF_EINVAL, "auto_probe_steps = '%s': expected 0..100000 (0: "
                           "the live estimate's first step)", val);
    return 0;
  }
  if (!strcmp(key, "train_seed") || !strcmp(key, "noise_seed")) {
    if (btf_parse_u64(val, !strcmp(key, "train_seed") ? &c->train_seed : &c->noise_seed))
      return btf_error_set(err, BTF_EINVAL, "%s = '%s': expected an unsigned integer", key,
                           val);
    return 0;
  }
  if (!strcmp(key, "select_trials")) {
    int v;
    if (btf_parse_int(val, 0, 100000000, &v))
      return btf_error_set(err, BTF_EINVAL, "select_trials = '%s': expected 0..1e8", val);
    c->select_trials = v;
    return 0;
  }
  if (!strcmp(key, "final_fit")) {
    if (strcmp(val, "log") && strcmp(val, "relative"))
      return btf_error_set(err, BTF_EINVAL, "final_fit = '%s': expected log or relative", val);
    c->final_log = !strcmp(val, "log");
    return 0;
  }
  if (!strcmp(key, "auto_exposure")) {
    if (p_bool(val, &c->expo.meter))
      return btf_error_set(err, BTF_EINVAL, "auto_exposure = '%s': expected yes or no", val);
    return 0;
  }
  if (!strcmp(key, "early_stop")) {
    if (p_bool(val, &c->early_stop))
      return btf_error_set(err, BTF_EINVAL, "early_stop = '%s': expected yes or no", val);
    return 0;
  }
  struct { const char *k; int *i; double *d; double lo, hi; } keys[] = {
    {"n_s", &c->n_s, NULL, 0, 100000},
    {"passes", &c->passes, NULL, 1, 8},
    {"train_count", &c->train_count, NULL, 1, 64},
    {"rank", &c->rank, NULL, 0, 100000},
    {"dims", &c->dims, NULL, 0, 1000000},
    {"train_iters", &c->train_iters, NULL, 1, 10000},
    {"max_bracket", &c->expo.max_bracket, NULL, 1, 8},
    {"plateau_steps", &c->plateau_steps, NULL, 1, 100000},
    {"solver_queue_len", &c->solver_queue_len, NULL, 1, 4096},
    {"log_shrink_rank", &c->log_rank, NULL, 1, 256},
    {"log_gamma", NULL, &c->log_gamma, 0, 100},
    {"fallback_budget", NULL, &c->fallback_budget, 1, 50},
    {"snr_target", NULL, &c->expo.snr_target, 1, 1e4},
    {"low_quantile", NULL, &c->expo.low_frac, 0, 0.5},
    {"saturated_tolerance", NULL, &c->expo.sat_tol, 0, 0.5},
    {"select_time_s", NULL, &c->select_time_s, 0, 86400},
    {"target_err", NULL, &c->target_err, 0, 10},
    {"target_log_rmse", NULL, &c->target_log_rmse, 0, 100},
    {"stop_gain", NULL, &c->stop_gain, 0, 0.99},
    {"plateau_rel", NULL, &c->plateau_rel, 0, 1},
  };
  for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++) {
    if (strcmp(key, keys[i].k)) continue;
    int bad = keys[i].i ? btf_parse_int(val, (int)keys[i].lo, (int)keys[i].hi, keys[i].i)
                        : btf_parse_double(val, keys[i].lo, keys[i].hi, keys[i].d);
    if (bad)
      return btf_error_set(err, BTF_EINVAL, "%s = '%s' is not a number in [%g, %g]", key, val,
                           keys[i].lo, keys[i].hi);
    return 0;
  }
  return btf_error_set(err, BTF_EINVAL, "unknown key '%s' in [defaults]", key);
}

static int on_kv(void *user, const char *section, const char *key, const char *val)
{
  ctx_t *x = user;
  if (x->rc) return 1; /* report the first error only */
  int rc;
  if (!strcmp(section, "daemon"))
    rc = on_daemon(x, key, val);
  else if (!strcmp(section, "rig"))
    rc = on_rig(x, key, val);
  else if (!strcmp(section, "defaults"))
    rc = on_defaults(x, key, val);
  else
    rc = btf_error_set(x->err, BTF_EINVAL, "unknown section [%s] (expected daemon, rig, "
                       "defaults)", section);
  if (rc) {
    x->rc = rc;
    return 0;
  }
  return 1;
}

int btfd_config_load(btfd_config_t *c, const char *path, btf_error_t *err)
{
  btf_error_t e = {0};
  ctx_t x = {c, &e, 0};
  FILE *f = fopen(path, "r");
  if (!f) return btf_error_set(err, -errno, "%s: %s", path, strerror(errno));
  int r = ini_parse_file(f, on_kv, &x);
  fclose(f);
  if (x.rc) return btf_error_set(err, x.rc, "%s:%d: %.400s", path, r, e.msg);
  if (r > 0) return btf_error_set(err, BTF_EINVAL, "%s:%d: syntax error", path, r);
  if (r < 0) return btf_error_set(err, BTF_EIO, "%s: cannot read", path);
  return 0;
}

/* The console's files: a configured directory must hold them (a typo is
 * refused at start, not found by the operator's browser); unset, the
 * installed copy, else the build tree's beside the executable, else none
 * (GET / then says so). */
static int find_console(btfd_config_t *c, btf_error_t *err)
{
  char idx[1100];
  if (!strcmp(c->console_dir, "none")) return 0;
  if (c->console_dir[0]) {
    snprintf(idx, sizeof idx, "%s/index.html", c->console_dir);
    if (!btf_path_exists(idx))
      return btf_error_set(err, BTF_EINVAL, "console_dir = %s has no index.html (\"none\" "
                           "turns the console off)", c->console_dir);
    return 0;
  }
  snprintf(idx, sizeof idx, "%s/index.html", BTFD_CONSOLE_DIR);
  if (btf_path_exists(idx)) {
    snprintf(c->console_dir, sizeof c->console_dir, "%s", BTFD_CONSOLE_DIR);
    return 0;
  }
  char exe[900];
  ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
  if (n > 0) {
    exe[n] = 0;
    char *slash = strrchr(exe, '/');
    if (slash) *slash = 0;
    snprintf(idx, sizeof idx, "%s/console/index.html", exe);
    if (btf_path_exists(idx)) snprintf(c->console_dir, sizeof c->console_dir, "%s/console", exe);
  }
  if (!c->console_dir[0]) snprintf(c->console_dir, sizeof c->console_dir, "none");
  return 0;
}

int btfd_config_finish(btfd_config_t *c, btf_error_t *err)
{
  int rc;
  if (!c->state_dir[0]) {
    const char *sd = getenv("STATE_DIRECTORY"); /* systemd StateDirectory= */
    const char *xdg = getenv("XDG_STATE_HOME");
    const char *home = getenv("HOME");
    if (sd && *sd) {
      /* may list several, colon-separated: the first is ours */
      snprintf(c->state_dir, sizeof c->state_dir, "%.*s", (int)strcspn(sd, ":"), sd);
    } else if (geteuid() == 0) {
      snprintf(c->state_dir, sizeof c->state_dir, "/var/lib/btfd");
    } else if (xdg && *xdg) {
      snprintf(c->state_dir, sizeof c->state_dir, "%s/btfd", xdg);
    } else if (home && *home) {
      snprintf(c->state_dir, sizeof c->state_dir, "%s/.local/state/btfd", home);
    } else {
      return btf_error_set(err, BTF_EINVAL, "no state_dir: set it in the config or with "
                           "--state-dir");
    }
  }
  if ((rc = find_console(c, err))) return rc;
  if (!btfd_config_is_loopback(c->listen_host) && c->n_tokens == 0)
    return btf_error_set(err, BTF_EINVAL,
                         "listen %s is not a loopback address: [daemon] tokens are required "
                         "to serve it (without tokens btfd serves loopback only)",
                         c->listen_host);
  btf_log_set_level(NULL, btf_log_level_parse(c->log_default));
  for (int i = 0; i < c->n_log; i++)
    btf_log_set_level(c->log_subsys[i], btf_log_level_parse(c->log_level[i]));
  return 0;
}
