/* log.c — levelled logging to stderr, per subsystem.
 * Under systemd (JOURNAL_STREAM set by the manager for our stderr) each line
 * carries the sd-daemon "<N>" prefix so journald records the priority;
 * sd_journal_print is not used because it silently drops messages where no
 * journal runs. The level table is small and written rarely (at start-up);
 * a mutex keeps writers and readers consistent. */
#include "core.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_SUBSYS 32
static struct { char name[24]; int level; } table[MAX_SUBSYS];
static int n_table;
static int default_level = BTF_LOG_INFO;
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static int journal = -1;

void btf_log_set_level(const char *subsys, int level)
{
  pthread_mutex_lock(&lock);
  if (!subsys) {
    default_level = level;
  } else {
    int i;
    for (i = 0; i < n_table; i++)
      if (!strcmp(table[i].name, subsys))
        break;
    if (i == n_table && n_table < MAX_SUBSYS) {
      snprintf(table[i].name, sizeof table[i].name, "%s", subsys);
      n_table++;
    }
    if (i < MAX_SUBSYS)
      table[i].level = level;
  }
  pthread_mutex_unlock(&lock);
}

int btf_log_level_parse(const char *s)
{
  if (!s) return -1;
  if (!strcmp(s, "error")) return BTF_LOG_ERROR;
  if (!strcmp(s, "warn") || !strcmp(s, "warning")) return BTF_LOG_WARN;
  if (!strcmp(s, "info")) return BTF_LOG_INFO;
  if (!strcmp(s, "debug")) return BTF_LOG_DEBUG;
  return -1;
}

int btf_log_enabled(const char *subsys, int level)
{
  int lv = default_level;
  pthread_mutex_lock(&lock);
  for (int i = 0; subsys && i < n_table; i++)
    if (!strcmp(table[i].name, subsys)) {
      lv = table[i].level;
      break;
    }
  pthread_mutex_unlock(&lock);
  return level <= lv;
}

void btf_log(int level, const char *subsys, const char *fmt, ...)
{
  static const char *names[8] = {"", "", "", "ERROR", "WARN", "", "INFO", "DEBUG"};
  if (!btf_log_enabled(subsys, level))
    return;
  if (journal < 0)
    journal = getenv("JOURNAL_STREAM") != NULL;
  char line[1024];
  int n;
  if (journal)
    n = snprintf(line, sizeof line, "<%d>%s: ", level, subsys ? subsys : "btf");
  else
    n = snprintf(line, sizeof line, "%s %s: ", names[level & 7], subsys ? subsys : "btf");
  va_list ap;
  va_start(ap, fmt);
  if (n >= 0 && n < (int)sizeof line)
    vsnprintf(line + n, sizeof line - n, fmt, ap);
  va_end(ap);
  /* One fputs per line keeps lines from different threads whole. */
  size_t len = strlen(line);
  if (len + 2 < sizeof line) {
    line[len] = '\n';
    line[len + 1] = 0;
  }
  fputs(line, stderr);
}

double btf_now_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}
