/* btf-mpi.c — btf's MPI runs (btf-mpi.h; named apart from OpenMPI's mpi.h).
 * Without BTF_HAVE_MPI only the refusal. */
#include "tools/btf-mpi.h"

#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int btf_mpi_main(const char *who, int argc, char **argv,
                 int (*run)(int argc, char **argv, int rank, int size))
{
  int rank, size;
  btf_error_t err = {0};
  if (btf_mpi_start(&argc, &argv, &rank, &size, &err)) {
    fprintf(stderr, "btf %s: %s\n", who, err.msg);
    return 1;
  }
  const int rc = run(argc, argv, rank, size);
  btf_mpi_stop();
  return rc;
}

static int under_mpirun(void)
{
  const char *s = getenv("OMPI_COMM_WORLD_SIZE");
  return s && *s;
}

#ifdef BTF_HAVE_MPI
#include <mpi.h>

static int started;

int btf_mpi_start(int *argc, char ***argv, int *rank, int *size, btf_error_t *err)
{
  *rank = 0, *size = 1;
  if (!under_mpirun()) return 0;
  if (MPI_Init(argc, argv) != MPI_SUCCESS)
    return btf_error_set(err, BTF_EIO, "MPI_Init failed");
  started = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, rank);
  MPI_Comm_size(MPI_COMM_WORLD, size);
  return 0;
}

void btf_mpi_stop(void)
{
  if (started) MPI_Finalize();
  started = 0;
}

/* The lowest rank whose flag is set, size when none is, -1 when the
 * MPI_Allreduce itself failed: every agreement between the ranks. */
static int first_flagged(int flag)
{
  int rank, size;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  int mine = flag ? rank : size, first = size;
  if (MPI_Allreduce(&mine, &first, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD) != MPI_SUCCESS)
    return -1;
  return first;
}

int btf_mpi_agree(int rc_local, btf_error_t *err)
{
  int size;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const int first = first_flagged(rc_local != 0);
  if (first < 0) return btf_error_set(err, BTF_EIO, "MPI_Allreduce failed");
  if (first == size) return 0;
  return rc_local ? rc_local
                  : btf_error_set(err, BTF_EIO, "rank %d of %d failed (its output says why)",
                                  first, size);
}

enum { TAG_HEAD = 0, TAG_U, TAG_S, TAG_MASK, TAG_META, N_TAGS };

int btf_mpi_train_gather(void *user, int n, btf_train_mat_t *mats, int rc_local,
                         btf_error_t *err)
{
  (void)user;
  int rank, size;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  int rc = btf_mpi_agree(rc_local, err);
  if (rc) return rc;
  for (int i = 0; i < n; i++) {
    const int owner = i % size;
    if (owner == 0 || (rank != 0 && rank != owner)) continue;
    btf_train_mat_t *m = &mats[i];
    const int tag = i * N_TAGS;
    /* head: n_lv, c, has mask, meta length; fit; fingerprint; name */
    struct {
      int n_lv, c, has_mask, meta_len;
      double fit;
      uint64_t fp;
      char name[BTF_NAME_MAX];
    } h;
    if (rank == owner) {
      char *meta = json_dumps(m->meta, JSON_COMPACT);
      memset(&h, 0, sizeof h);
      h.n_lv = m->n_lv, h.c = m->c, h.has_mask = m->mask != NULL;
      h.meta_len = meta ? (int)strlen(meta) + 1 : 0;
      h.fit = m->fit, h.fp = m->rig_fp;
      memcpy(h.name, m->name, sizeof h.name);
      /* a failed dump still sends its head, so rank 0 is not left waiting */
      MPI_Send(&h, (int)sizeof h, MPI_BYTE, 0, tag + TAG_HEAD, MPI_COMM_WORLD);
      MPI_Send(m->U, h.n_lv * h.c, MPI_FLOAT, 0, tag + TAG_U, MPI_COMM_WORLD);
      MPI_Send(m->sigma, h.c, MPI_FLOAT, 0, tag + TAG_S, MPI_COMM_WORLD);
      if (h.has_mask) MPI_Send(m->mask, h.n_lv, MPI_BYTE, 0, tag + TAG_MASK, MPI_COMM_WORLD);
      if (h.meta_len) MPI_Send(meta, h.meta_len, MPI_CHAR, 0, tag + TAG_META, MPI_COMM_WORLD);
      free(meta);
      continue;
    }
    /* rank 0: every part is received, even after an error, so the owner
     * finishes its sends */
    MPI_Recv(&h, (int)sizeof h, MPI_BYTE, owner, tag + TAG_HEAD, MPI_COMM_WORLD,
             MPI_STATUS_IGNORE);
    const size_t nu = (size_t)h.n_lv * h.c;
    m->U = malloc(sizeof(float) * (nu ? nu : 1));
    m->sigma = malloc(sizeof(float) * (h.c > 0 ? h.c : 1));
    m->mask = h.has_mask ? malloc(h.n_lv > 0 ? h.n_lv : 1) : NULL;
    char *meta = h.meta_len ? malloc(h.meta_len) : NULL;
    if (!m->U || !m->sigma || (h.has_mask && !m->mask) || (h.meta_len && !meta)) {
      /* cannot hold them: fail after draining the sends into one buffer */
      rc = btf_error_set(err, BTF_ENOMEM, "train: out of memory for %s's fit", h.name);
      free(m->U), free(m->sigma), free(m->mask), free(meta);
      m->U = m->sigma = NULL, m->mask = NULL, meta = NULL;
    }
    MPI_Status st;
    for (int part = TAG_U; part < N_TAGS; part++) {
      if ((part == TAG_MASK && !h.has_mask) || (part == TAG_META && !h.meta_len)) continue;
      void *dst = part == TAG_U ? (void *)m->U : part == TAG_S ? (void *)m->sigma
                : part == TAG_MASK ? (void *)m->mask : (void *)meta;
      MPI_Datatype ty = part == TAG_U || part == TAG_S ? MPI_FLOAT : MPI_BYTE;
      int cnt = part == TAG_U ? (int)nu : part == TAG_S ? h.c : part == TAG_MASK ? h.n_lv
                                                                                 : h.meta_len;
      if (dst) {
        MPI_Recv(dst, cnt, ty, owner, tag + part, MPI_COMM_WORLD, &st);
      } else {
        /* drain what cannot be kept */
        MPI_Probe(owner, tag + part, MPI_COMM_WORLD, &st);
        int bytes;
        MPI_Get_count(&st, MPI_BYTE, &bytes);
        char *junk = malloc(bytes > 0 ? bytes : 1);
        MPI_Recv(junk, bytes, MPI_BYTE, owner, tag + part, MPI_COMM_WORLD, &st);
        free(junk);
      }
    }
    if (rc) continue;
    m->n_lv = h.n_lv, m->c = h.c, m->fit = h.fit, m->rig_fp = h.fp;
    memcpy(m->name, h.name, sizeof m->name);
    m->name[sizeof m->name - 1] = 0;
    m->meta = meta ? json_loads(meta, 0, NULL) : NULL;
    free(meta);
    if (!m->meta) rc = btf_error_set(err, BTF_EFORMAT, "train: %s's record from rank %d is not "
                                     "JSON", m->name, owner);
  }
  return rc;
}

int btf_mpi_gather_bytes(const void *mine, size_t n, void **all, size_t *n_all, int rc_local,
                         btf_error_t *err)
{
  *all = NULL, *n_all = 0;
  int rank, size;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  if (n > (size_t)INT_MAX && !rc_local)
    rc_local = btf_error_set(err, BTF_ERANGE, "gather: %zu bytes on rank %d", n, rank);
  int rc = btf_mpi_agree(rc_local, err);
  if (rc) return rc;
  int cnt = (int)n, *cnts = NULL, *dsp = NULL;
  if (rank == 0) {
    cnts = malloc(sizeof(int) * (size_t)size);
    dsp = malloc(sizeof(int) * (size_t)size);
  }
  rc = rank == 0 && (!cnts || !dsp) ? btf_error_set(err, BTF_ENOMEM, "gather: out of memory") : 0;
  if ((rc = btf_mpi_agree(rc, err))) {
    free(cnts), free(dsp);
    return rc;
  }
  MPI_Gather(&cnt, 1, MPI_INT, cnts, 1, MPI_INT, 0, MPI_COMM_WORLD);
  char *buf = NULL;
  if (rank == 0) {
    size_t tot = 0;
    for (int p = 0; p < size; p++) dsp[p] = (int)tot, tot += (size_t)cnts[p];
    if (tot > (size_t)INT_MAX)
      rc = btf_error_set(err, BTF_ERANGE, "gather: %zu bytes in all", tot);
    else if (!(buf = malloc(tot ? tot : 1)))
      rc = btf_error_set(err, BTF_ENOMEM, "gather: out of memory for %zu bytes", tot);
    *n_all = tot;
  }
  if ((rc = btf_mpi_agree(rc, err))) {
    free(cnts), free(dsp), free(buf);
    *n_all = 0;
    return rc;
  }
  rc = MPI_Gatherv(mine, cnt, MPI_BYTE, buf, cnts, dsp, MPI_BYTE, 0, MPI_COMM_WORLD) ==
               MPI_SUCCESS ? 0 : btf_error_set(err, BTF_EIO, "MPI_Gatherv failed");
  free(cnts), free(dsp);
  if (rc) free(buf), buf = NULL, *n_all = 0;
  *all = buf;
  return rc;
}

static int wlra_gather(void *user, double *X, int row_len, const int *off, int rc_local)
{
  (void)user;
  int size;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const int first = first_flagged(rc_local != 0);
  if (first < 0) return BTF_EIO;
  if (first < size) {
    /* every rank leaves with the failed one's code */
    int code = rc_local;
    MPI_Bcast(&code, 1, MPI_INT, first, MPI_COMM_WORLD);
    return code ? code : BTF_EIO;
  }
  int *cnt = malloc(sizeof(int) * (size_t)size), *dsp = malloc(sizeof(int) * (size_t)size);
  /* a rank short of memory cannot gather: agreed, like a failure */
  if (first_flagged(!cnt || !dsp) != size) {
    free(cnt), free(dsp);
    return BTF_ENOMEM;
  }
  for (int p = 0; p < size; p++) {
    cnt[p] = (off[p + 1] - off[p]) * row_len;
    dsp[p] = off[p] * row_len;
  }
  const int rc = MPI_Allgatherv(MPI_IN_PLACE, 0, MPI_DATATYPE_NULL, X, cnt, dsp, MPI_DOUBLE,
                                MPI_COMM_WORLD) == MPI_SUCCESS ? 0 : BTF_EIO;
  free(cnt), free(dsp);
  return rc;
}

static int wlra_sum(void *user, double *x, int n)
{
  (void)user;
  int size;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  double *all = malloc(sizeof(double) * (size_t)size * (n > 0 ? n : 1));
  if (first_flagged(!all) != size) {
    free(all);
    return BTF_ENOMEM;
  }
  int rc = MPI_Allgather(x, n, MPI_DOUBLE, all, n, MPI_DOUBLE, MPI_COMM_WORLD) == MPI_SUCCESS
               ? 0 : BTF_EIO;
  for (int i = 0; !rc && i < n; i++) {
    double s = 0;
    for (int p = 0; p < size; p++) s += all[(size_t)p * n + i];
    x[i] = s;
  }
  free(all);
  return rc;
}

int btf_mpi_wlra_comm(btf_wlra_comm_t *c, btf_error_t *err)
{
  (void)err;
  memset(c, 0, sizeof *c);
  MPI_Comm_rank(MPI_COMM_WORLD, &c->rank);
  MPI_Comm_size(MPI_COMM_WORLD, &c->size);
  c->gather = wlra_gather;
  c->sum = wlra_sum;
  return 0;
}

#else /* no MPI */

int btf_mpi_start(int *argc, char ***argv, int *rank, int *size, btf_error_t *err)
{
  (void)argc, (void)argv;
  *rank = 0, *size = 1;
  if (under_mpirun())
    return btf_error_set(err, BTF_EINVAL, "this btf was built without MPI, so under mpirun each "
                         "copy would do all the work: rebuild with meson -Dmpi=enabled");
  return 0;
}

void btf_mpi_stop(void) {}

int btf_mpi_train_gather(void *user, int n, btf_train_mat_t *mats, int rc_local,
                         btf_error_t *err)
{
  (void)user, (void)n, (void)mats;
  return rc_local ? rc_local : btf_error_set(err, BTF_EINVAL, "train: no MPI in this build");
}
int btf_mpi_wlra_comm(btf_wlra_comm_t *c, btf_error_t *err)
{
  memset(c, 0, sizeof *c);
  return btf_error_set(err, BTF_EINVAL, "this btf was built without MPI");
}

int btf_mpi_agree(int rc_local, btf_error_t *err)
{
  (void)err;
  return rc_local;
}

int btf_mpi_gather_bytes(const void *mine, size_t n, void **all, size_t *n_all, int rc_local,
                         btf_error_t *err)
{
  *all = NULL, *n_all = 0;
  if (rc_local) return rc_local;
  if (!(*all = malloc(n ? n : 1))) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  if (n) memcpy(*all, mine, n);
  *n_all = n;
  return 0;
}
#endif
