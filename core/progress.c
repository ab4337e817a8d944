/* progress.c — a terminal progress bar with rate and ETA.
 * Drawn only when stderr is a terminal (or BTF_PROGRESS=1 forces it), so
 * logs and CI output stay clean. The ETA is the elapsed time scaled by the
 * remaining fraction: plain, and honest for the steady loops we time. */
#include <pthread.h>
#include "core.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

void btf_fmt_clock(char *buf, size_t n, double s)
{
  if (!(s >= 0 && s <= 1e7)) {
    snprintf(buf, n, "--:--");
    return;
  }
  const int t = (int)(s + 0.5);
  if (t >= 3600)
    snprintf(buf, n, "%d:%02d:%02d", t / 3600, t / 60 % 60, t % 60);
  else
    snprintf(buf, n, "%d:%02d", t / 60, t % 60);
}

static void draw(btf_progress_t *p, int final)
{
  double now = btf_now_s();
  if (!final && now - p->t_last_draw < 0.1)
    return;
  p->t_last_draw = now;
  double el = now - p->t0;
  double frac = p->total > 0 ? p->done / p->total : 0;
  if (frac > 1) frac = 1;
  double eta = frac > 0 ? el * (1 - frac) / frac : -1;
  char e1[16], e2[16];
  btf_fmt_clock(e1, sizeof e1, el);
  btf_fmt_clock(e2, sizeof e2, final ? 0 : eta);
  char bar[31];
  int k = (int)(frac * 30);
  for (int i = 0; i < 30; i++)
    bar[i] = i < k ? '#' : '.';
  bar[30] = 0;
  fprintf(stderr, "\r%-20s [%s] %5.1f%%  %s elapsed, ETA %s ", p->label, bar,
          100 * frac, e1, e2);
  if (final)
    fputc('\n', stderr);
  fflush(stderr);
  p->drawn = 1;
}

void btf_progress_begin(btf_progress_t *p, const char *label, double total)
{
  memset(p, 0, sizeof *p);
  snprintf(p->label, sizeof p->label, "%s", label);
  p->total = total;
  p->t0 = btf_now_s();
  const char *f = getenv("BTF_PROGRESS");
  p->enabled = f ? atoi(f) != 0 : isatty(2);
  if (p->enabled)
    draw(p, 0);
}

void btf_progress_update(btf_progress_t *p, double done)
{
  p->done = done;
  if (p->enabled)
    draw(p, 0);
}

void btf_progress_end(btf_progress_t *p)
{
  p->done = p->total;
  if (p->enabled)
    draw(p, 1);
}

/* ---- the parallel for (core.h) ------------------------------------------- */
typedef struct pf {
  int n, next;
  btf_task_fn fn;
  void *ctx;
} pf_t;

static void *pf_worker(void *arg)
{
  pf_t *p = arg;
  for (;;) {
    int i = __atomic_fetch_add(&p->next, 1, __ATOMIC_RELAXED);
    if (i >= p->n) return NULL;
    p->fn(p->ctx, i);
  }
}

void btf_parallel_for(int n, int threads, btf_task_fn fn, void *ctx)
{
  pf_t p = {n, 0, fn, ctx};
  if (threads > n) threads = n;
  pthread_t tid[64];
  int started = 0;
  for (int t = 1; t < threads && t < 64; t++)
    if (!pthread_create(&tid[started], NULL, pf_worker, &p)) started++;
  pf_worker(&p); /* the caller works too; if no thread started it does all */
  for (int t = 0; t < started; t++) pthread_join(tid[t], NULL);
}
