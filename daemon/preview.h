/* preview.h — a scan's preview.png: a labelled grid of the reconstruction
 * under a few light directions, with the scan's progress and its running
 * estimate written above it.
 *
 * The cells are one view (a rotation and camera) under up to
 * BTFD_PREVIEW_MAX LEDs spread from the zenith to the horizon
 * (btfd_preview_leds), so a glance shows the top light, the middle of the
 * dome and the grazing light, where a wrong fit shows first. Each cell is
 * tone-mapped on its own (core's rule, exposure 1 / (4 median)): a grazing
 * cell is darker than a top one by orders of magnitude and would be black
 * at a shared exposure. Drawn with cairo, written with core's PNG writer
 * (tmp, fsync, rename), so a reader never sees half a picture.
 */
#ifndef BTFD_PREVIEW_H
#define BTFD_PREVIEW_H

#include "core/core.h"

#define BTFD_PREVIEW_MAX 4
/* Each cell's images are scaled by an integer factor to at least this many
 * pixels along their longer side (nearest neighbour: texels stay visible). */
#define BTFD_PREVIEW_CELL_PX 128

/* Up to max (<= BTFD_PREVIEW_MAX) LEDs of rig g for the grid, one per ring
 * (LEDs within BTF_RIG_RING_TOL_DEG of inclination): the LED nearest each of
 * the inclinations 0, 1/3, 2/3 and 1 of the way from the dome's highest
 * LED to its lowest, on a ring not taken yet (lowest index on ties), then
 * ordered from the top down. Returns how many: fewer on a dome of fewer
 * rings. */
int btfd_preview_leds(const btf_rig_t *g, int *leds, int max);

/* The grid layout for w x h texel images: the cell scale, and the PNG's
 * size for n cells (wider where the title or subtitle needs it). */
void btfd_preview_size(int w, int h, int n, int *scale, int *width, int *height);

/* Writes path: cells img[k] (w x h x 3 floats, rows top first) under the
 * labels label[k], title and subtitle above (either may be NULL). */
int btfd_preview_write(const char *path, int w, int h, int n, const float *const *img,
                       const char *const *label, const char *title, const char *subtitle,
                       btf_error_t *err);

#endif
