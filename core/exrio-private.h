/* exrio-private.h — the small slice of the OpenEXR C core that core/ uses:
 * write a file of one or more scanline parts with named HALF/FLOAT channels
 * and a few string / int / float-vector attributes, and read such parts
 * back channel by channel, matched by name (the file stores channels sorted
 * by name, so order is never meaningful).
 *
 * Memory layout is described per channel by a base pointer and byte strides,
 * so callers hand over their own matrices (a view block, U, V) without
 * repacking: pixel (x, y) of a channel lives at
 *   base + y * line_stride + x * pixel_stride.
 * On write the memory type equals the file type (HALF memory is uint16_t
 * bits, see btf__float_to_half); on read memory is always float and HALF
 * channels are widened exactly.
 *
 * Not part of core.h: internal to core/, names carry the btf__ prefix.
 */
#ifndef BTF_EXRIO_PRIVATE_H
#define BTF_EXRIO_PRIVATE_H

#include "core.h"

#include <stdint.h>

/* Channel types in the file (values match exr_pixel_type_t). */
enum { BTF__EXR_UINT = 0, BTF__EXR_HALF = 1, BTF__EXR_FLOAT = 2 };

/* EXR channel names are at most 31 bytes without long-name support. */
#define BTF__EXR_NAME_MAX 32

typedef struct btf__exr_chan {
  char name[BTF__EXR_NAME_MAX];
  int type;             /* BTF__EXR_HALF or BTF__EXR_FLOAT (write: file + memory type) */
  void *base;           /* pixel (0,0); read: float, write: const data of `type` */
  int64_t pixel_stride; /* bytes */
  int64_t line_stride;  /* bytes */
} btf__exr_chan_t;

enum { BTF__EXR_ATTR_STRING = 1, BTF__EXR_ATTR_INT, BTF__EXR_ATTR_FLOATV };
typedef struct btf__exr_attr {
  const char *name;
  int kind;
  const char *s;        /* STRING */
  int32_t i;            /* INT */
  const float *fv;      /* FLOATV */
  int32_t n;            /* FLOATV length */
} btf__exr_attr_t;

typedef struct btf__exr_part_desc {
  const char *name;     /* part name; NULL only for a single-part file */
  int width, height;
  int compression;      /* exr_compression_t; core/ writes EXR_COMPRESSION_NONE */
  int n_chan;
  const btf__exr_chan_t *chan;
  int n_attr;
  const btf__exr_attr_t *attr;
} btf__exr_part_desc_t;

/* Writes the parts to path + ".tmp", fsyncs it, renames it onto path and
 * fsyncs the directory, so path is either the old file or the whole new
 * one. On failure the temporary file is removed. */
int btf__exr_write_atomic(const char *path, const btf__exr_part_desc_t *parts,
                          int n_parts, btf_error_t *err);

/* ---- reading ---- */
typedef struct btf__exr_in btf__exr_in_t;

/* Opens path and parses its header. Errors name the file. */
int btf__exr_open(const char *path, btf__exr_in_t **out, btf_error_t *err);
void btf__exr_close(btf__exr_in_t *f);
int btf__exr_n_parts(const btf__exr_in_t *f);
/* Part name or NULL (an unnamed single part). */
const char *btf__exr_part_name(const btf__exr_in_t *f, int part);
/* Index of the part called name, or -1. */
int btf__exr_find_part(const btf__exr_in_t *f, const char *name);
/* Checks the part is a flat scanline image with unsubsampled channels and
 * returns its data-window size. */
int btf__exr_part_info(const btf__exr_in_t *f, int part, int *width, int *height,
                       btf_error_t *err);
int btf__exr_n_chan(const btf__exr_in_t *f, int part);
/* Name and type of channel i (file order: sorted by name). */
const char *btf__exr_chan_name(const btf__exr_in_t *f, int part, int i, int *type);
/* Index of the named channel or -1. */
int btf__exr_find_chan(const btf__exr_in_t *f, int part, const char *name);
/* Attributes: return 0, BTF_ENOTFOUND if absent, BTF_EFORMAT if of another
 * type. Returned pointers live as long as f. */
int btf__exr_attr_string(const btf__exr_in_t *f, int part, const char *name,
                         const char **s);
int btf__exr_attr_int(const btf__exr_in_t *f, int part, const char *name, int32_t *v);
int btf__exr_attr_floatv(const btf__exr_in_t *f, int part, const char *name,
                         const float **v, int32_t *n);
/* Decodes the listed channels of a part into float memory (chan[i].type is
 * ignored; HALF widens exactly). Every listed channel must exist; channels
 * of the file that are not listed are skipped. Truncated or corrupt chunks
 * give BTF_EFORMAT / BTF_EIO with the file name, never a crash. */
int btf__exr_read_part(btf__exr_in_t *f, int part, const btf__exr_chan_t *chan,
                       int n_chan, btf_error_t *err);
const char *btf__exr_path(const btf__exr_in_t *f);

/* ---- half floats ----
 * IEEE 754 binary16. float -> half rounds to nearest, ties to even, keeps
 * subnormals, maps overflow (|x| >= 65520) to +-Inf and NaN to a quiet NaN.
 * half -> float is exact. */
uint16_t btf__float_to_half(float f);
float btf__half_to_float(uint16_t h);
#define BTF__HALF_MAX 65504.0f

#endif
