/* btf-mpi.h — `btf` under mpirun (meson feature mpi, OpenMPI).
 *
 * A command that can spread its work calls btf_mpi_start: launched by
 * mpirun (OMPI_COMM_WORLD_SIZE in the environment) it joins the job and
 * gives its rank and the job's size; run on its own it is rank 0 of 1 and
 * MPI is never initialised, so plain runs pay nothing. A btf built without
 * the feature refuses to run under mpirun, since each copy would then do
 * the whole work and write the same files.
 */
#ifndef BTF_TOOLS_BTF_MPI_H
#define BTF_TOOLS_BTF_MPI_H

#include "core/core.h"
#include "solver/train.h"

int btf_mpi_start(int *argc, char ***argv, int *rank, int *size, btf_error_t *err);
/* Ends the job's MPI (a no-op when btf_mpi_start did not start it). */
void btf_mpi_stop(void);
/* A command that can spread its work: btf_mpi_start, then
 * run(argc, argv, rank, size), then btf_mpi_stop; a start that fails says
 * "btf WHO: why" and returns 1. */
int btf_mpi_main(const char *who, int argc, char **argv,
                 int (*run)(int argc, char **argv, int rank, int size));
/* btf_train_gather_fn over MPI_COMM_WORLD: every rank learns whether any
 * failed (MPI_Allreduce), then each material's owner (i % size) sends its
 * fit to rank 0, one message per part, tagged by material. */
int btf_mpi_train_gather(void *user, int n, btf_train_mat_t *mats, int rc_local,
                         btf_error_t *err);

/* 0 on every rank when every rank's rc_local is 0; otherwise each rank
 * returns its own code, or BTF_EIO naming the first failed rank (its own
 * output says why). Without MPI: rc_local. */
int btf_mpi_agree(int rc_local, btf_error_t *err);
/* Every rank's n bytes at mine, concatenated in rank order into *all on
 * rank 0 (malloc'd, *n_all bytes; NULL and 0 elsewhere), after the ranks
 * agree on rc_local as btf_mpi_agree does. */
int btf_mpi_gather_bytes(const void *mine, size_t n, void **all, size_t *n_all, int rc_local,
                         btf_error_t *err);

/* The hooks of one material's fit over every rank of MPI_COMM_WORLD
 * (solver.h btf_wlra_comm_t): the blocks gathered with MPI_Allgatherv
 * after an MPI_Allreduce that agrees on failure, and sums in rank order
 * over an MPI_Allgather, so every rank holds the same bits. rank and size
 * are the job's. Without MPI: BTF_EINVAL. */
int btf_mpi_wlra_comm(btf_wlra_comm_t *c, btf_error_t *err);

#endif
