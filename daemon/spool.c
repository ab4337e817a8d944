/* spool.c — the frame spool of a scan: one merged frame per finished step,
 * scan_dir/frames/s{NNNNN}.exr (core btf_frame_write).
 *
 * Invariant (the crash guarantee): a step is recorded by the store only
 * after its file is whole under its final name. btf_frame_write writes
 * PATH.tmp, fsyncs it, renames it onto PATH and fsyncs the directory, so at
 * any instant of a kill -9 the final name holds either nothing, the old
 * whole file, or the new whole file; the executor calls on_frame (the
 * store's commit) only after this returns. A leftover PATH.tmp is garbage
 * and is overwritten by the next write of that step. On resume, a recorded
 * frame is read back and verified (checksum, step, rotation, pattern,
 * schedule fingerprint) before the solver sees it.
 *
 * The schedule fingerprint (patterns btf_sched_fingerprint: the rig and
 * basis fingerprints, the pattern matrix and every step's rotation, pattern
 * and exposures) ties a frame to the schedule it was taken for: a frame
 * from another schedule left in the directory is refused, never folded in.
 */
#include "daemon/scan-private.h"

#include <stdio.h>
#include <string.h>

uint64_t btfd_spool_schedule_fp(const btfd_scan_t *s)
{
  /* the schedule as loaded: a class switch (switch.c) amends its steps
   * later, and every frame, before and after, belongs to this scan */
  return s->spool_fp;
}

int btfd_spool_write(btfd_scan_t *s, btf_frame_t *f, char *path, size_t n, btf_error_t *err)
{
  btf_frame_path(path, n, s->frames_dir, f->step);
  return btf_frame_write(path, f, err);
}

int btfd_spool_read(btfd_scan_t *s, int step, btf_frame_t *f, btf_error_t *err)
{
  char path[1200];
  btf_frame_path(path, sizeof path, s->frames_dir, step);
  memset(f, 0, sizeof *f);
  int rc = btf_frame_read(path, f, err);
  if (rc)
    return rc; /* err names the file and the cause (checksum mismatch: BTF_EFORMAT) */
  const btf_sched_step_t *st = &s->sched.steps[step];
  const char *bad = NULL;
  if (f->step != step)
    bad = "step";
  else if (f->rot != st->rot)
    bad = "rot";
  else if (f->pat != st->pat)
    bad = "pat";
  else if (f->n_cam != s->n_cam || f->width != s->geom->width || f->height != s->geom->height)
    bad = "size";
  else if (f->schedule_fp != btfd_spool_schedule_fp(s))
    bad = "schedule_fp";
  if (bad) {
    btf_frame_free(f);
    return btf_error_set(err, BTF_EMISMATCH,
                         "%s: recorded frame does not belong to step %d of this scan's "
                         "schedule (field \"%s\" differs)",
                         path, step, bad);
  }
  return 0;
}
