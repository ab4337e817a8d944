/* data.c — the dense in-memory BTF, aligned allocation and small file
 * helpers (mkdir -p, fsync of files and directories). */
#include "core.h"

#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

/* Buffers of 2 MB and more are 2 MB aligned and advised for transparent
 * huge pages. The solver streams such buffers (a 55 MB Khatri-Rao cache,
 * D read column-wise at a 3 KB stride, one row per 4 KB page) and a fresh
 * one is faulted in every sweep: with 4 KB pages, page faults and TLB
 * misses cost 13% of a WLRA sweep on a sim leather (bench-wlra, solver
 * header). Advice only: with THP "never" it changes nothing. */
#define HUGE_BYTES ((size_t)2 << 20)

void *btf_alloc(size_t bytes)
{
  void *p = NULL;
  if (bytes >= HUGE_BYTES) {
    if (posix_memalign(&p, HUGE_BYTES, bytes))
      return NULL;
#ifdef MADV_HUGEPAGE
    (void)madvise(p, bytes, MADV_HUGEPAGE);
#endif
    return p;
  }
  if (posix_memalign(&p, 64, bytes ? bytes : 64))
    return NULL;
  return p;
}

void *btf_calloc(size_t n, size_t size)
{
  if (size && n > SIZE_MAX / size) return NULL;
  void *p = btf_alloc(n * size);
  if (p) memset(p, 0, n * size);
  return p;
}

void btf_free(void *p) { free(p); }

int btf_data_alloc(btf_data_t *b, const btf_rig_t *rig, const char *name)
{
  memset(b, 0, sizeof *b);
  if (btf_rig_copy(&b->rig, rig)) return BTF_ENOMEM;
  b->n_lv = btf_rig_n_lv(rig);
  b->n_tx = btf_rig_n_tx(rig);
  b->m = btf_calloc((size_t)b->n_lv * b->n_tx, sizeof(float));
  if (!b->m) {
    btf_rig_free(&b->rig);
    return BTF_ENOMEM;
  }
  snprintf(b->name, sizeof b->name, "%s", name ? name : "");
  return 0;
}

void btf_data_free(btf_data_t *b)
{
  if (!b) return;
  btf_rig_free(&b->rig);
  btf_free(b->m);
  free(b->provenance_json);
  memset(b, 0, sizeof *b);
}

int btf_mkdir_p(const char *path, btf_error_t *err)
{
  char buf[4096];
  if (snprintf(buf, sizeof buf, "%s", path) >= (int)sizeof buf)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", path);
  if (!buf[0]) /* the loop below starts at buf + 1 */
    return btf_error_set(err, BTF_EINVAL, "mkdir: empty path");
  for (char *p = buf + 1;; p++) {
    if (*p == '/' || *p == 0) {
      char c = *p;
      *p = 0;
      if (mkdir(buf, 0777) && errno != EEXIST)
        return btf_error_set(err, -errno, "mkdir %s: %s", buf, strerror(errno));
      *p = c;
      if (!c) break;
    }
  }
  return 0;
}

int btf_fsync_path(const char *path)
{
  int fd = open(path, O_RDONLY | O_CLOEXEC);
  if (fd < 0) return -errno;
  int rc = fsync(fd) ? -errno : 0;
  close(fd);
  return rc;
}

uint64_t btf_fnv1a(uint64_t h, const void *p, size_t n)
{
  const unsigned char *b = p;
  for (size_t i = 0; i < n; i++) h = (h ^ b[i]) * 0x100000001b3ULL;
  return h;
}

int btf_path_exists(const char *path)
{
  struct stat st;
  return stat(path, &st) == 0;
}
