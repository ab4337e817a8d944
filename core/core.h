/* core.h — the one header other modules include from core/.
 *
 * Model: a BTF is a matrix B (n_lv x n_tx) of float32, row-major, one row per
 * light/view combination and one column per texel and colour channel:
 *   lv  = (rot * n_cam + cam) * n_led + led
 *   col = (y * width + x) * 3 + ch
 * so one view (rot, cam) is the contiguous block of n_led rows starting at
 * row (rot * n_cam + cam) * n_led. Everything that streams does so by view.
 *
 * Errors: functions return 0 or a negative code. Our codes start at
 * -BTF_EBASE so they never collide with -errno; btf_strerror() knows both and
 * is thread-safe. Where the operator needs detail, a btf_error_t is filled.
 */
#ifndef BTF_CORE_H
#define BTF_CORE_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#define BTF_EBASE 10000
enum btf_errcode {
  BTF_OK = 0,
  BTF_EINVAL = -(BTF_EBASE + 1),  /* bad argument or input value */
  BTF_ENOMEM = -(BTF_EBASE + 2),  /* allocation failed */
  BTF_EIO = -(BTF_EBASE + 3),     /* read/write failed */
  BTF_EFORMAT = -(BTF_EBASE + 4), /* file exists but is not what we expect */
  BTF_ENUMERIC = -(BTF_EBASE + 5),/* NaN/Inf, singular or ill-conditioned */
  BTF_ENOTFOUND = -(BTF_EBASE + 6),
  BTF_EUNSUPPORTED = -(BTF_EBASE + 7),
  BTF_ERANGE = -(BTF_EBASE + 8),  /* size or index out of range */
  BTF_EMISMATCH = -(BTF_EBASE + 9), /* geometries or sizes do not agree */
  BTF_ECANCELED = -(BTF_EBASE + 10),
  BTF_ETIMEDOUT = -(BTF_EBASE + 11),
  BTF_EDEVICE = -(BTF_EBASE + 12),
  BTF_EBUSY = -(BTF_EBASE + 13),
  BTF_ESTATE = -(BTF_EBASE + 14), /* operation not valid in this state */
  BTF_ELAST = -(BTF_EBASE + 15)
};

/* Static string for our codes; for -errno a thread-local buffer. Never NULL. */
const char *btf_strerror(int code);

/* Operator-facing detail. Every function taking a btf_error_t * accepts NULL. */
typedef struct btf_error {
  int code;
  char msg[512];
} btf_error_t;

/* Fills err (if non-NULL) and returns code, so callers can
 * `return btf_error_set(err, BTF_EINVAL, "rank %d > %d", c, n);`. */
int btf_error_set(btf_error_t *err, int code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* ---- logging ------------------------------------------------------------
 * Lines go to stderr. Under systemd (JOURNAL_STREAM set) each line starts
 * with the sd-daemon "<N>" priority prefix so journald keeps the level;
 * elsewhere "LEVEL subsys: message". Levels are per subsystem.
 */
enum btf_log_level {
  BTF_LOG_ERROR = 3,
  BTF_LOG_WARN = 4,
  BTF_LOG_INFO = 6,
  BTF_LOG_DEBUG = 7
};
/* subsys NULL sets the default for all subsystems without their own level. */
void btf_log_set_level(const char *subsys, int level);
/* Parses "error|warn|info|debug"; returns -1 if unknown. */
int btf_log_level_parse(const char *s);
int btf_log_enabled(const char *subsys, int level);
void btf_log(int level, const char *subsys, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
#define BTF_ERR(sub, ...) btf_log(BTF_LOG_ERROR, sub, __VA_ARGS__)
#define BTF_WARN(sub, ...) btf_log(BTF_LOG_WARN, sub, __VA_ARGS__)
#define BTF_INFO(sub, ...) btf_log(BTF_LOG_INFO, sub, __VA_ARGS__)
#define BTF_DBG(sub, ...)                                                      \
  do {                                                                         \
    if (btf_log_enabled(sub, BTF_LOG_DEBUG))                                   \
      btf_log(BTF_LOG_DEBUG, sub, __VA_ARGS__);                                \
  } while (0)

/* ---- progress -----------------------------------------------------------
 * A one-line bar with rate and ETA, redrawn on stderr at most 10 times a
 * second, only when stderr is a terminal (or BTF_PROGRESS=1). Not thread-safe:
 * one owner updates it. */
typedef struct btf_progress {
  char label[48];
  double total, done;
  double t0, t_last_draw;
  int enabled, drawn;
} btf_progress_t;
/* fn(ctx, i) for i in 0..n-1 on up to `threads` threads (the caller is one
 * of them; no more than 64): indices are handed out one by one as threads
 * free up, so the result may depend on i but must not depend on which
 * thread ran it. A thread that cannot be started costs only speed. */
typedef void (*btf_task_fn)(void *ctx, int i);
void btf_parallel_for(int n, int threads, btf_task_fn fn, void *ctx);

/* A duration as a clock reads it, for progress lines and ETAs: "M:SS"
 * under an hour, "H:MM:SS" from one, rounded to the second; "--:--" for
 * a negative, non-finite or absurd (> 1e7 s) one (an ETA not known yet). */
void btf_fmt_clock(char *b, size_t n, double s);
void btf_progress_begin(btf_progress_t *p, const char *label, double total);
void btf_progress_update(btf_progress_t *p, double done);
void btf_progress_end(btf_progress_t *p);

/* Monotonic seconds. */
double btf_now_s(void);

/* ---- numbers from text (parse.c) ------------------------------------------
 * Config values, command-line options and device replies: the whole string
 * is the number (no empty string, no trailing text, no overflow), within
 * [lo, hi]; a double is also finite; an int or long is decimal; a u64
 * takes any base strtoull does (a seed may be hex) and refuses a sign
 * ("-1" would wrap). 0, or -1 with *out untouched: the caller says what
 * it expected. */
int btf_parse_long(const char *s, long lo, long hi, long *out);
int btf_parse_int(const char *s, int lo, int hi, int *out);
int btf_parse_double(const char *s, double lo, double hi, double *out);
int btf_parse_u64(const char *s, uint64_t *out);

/* ---- rig geometry -------------------------------------------------------
 * Directions are unit vectors in the rig frame: z is the sample normal when
 * the turntable is at 0, x points to azimuth 0. Rotation r turns the sample
 * by rot_deg[r] about z; in the *sample's* frame that rotates both light and
 * view by -rot_deg[r]. Cameras sit on an arc at azimuth 0 with inclinations
 * (angle from the zenith) from cam_min_deg to cam_max_deg, as on the Bonn
 * dome; LEDs sit on rings of constant inclination over the hemisphere.
 */
#define BTF_NAME_MAX 64
typedef struct btf_rig {
  char name[BTF_NAME_MAX];   /* preset name, or "custom"/"imported" */
  int n_led, n_cam, n_rot;
  int width, height;         /* texels */
  int rank_c, dims_d;        /* preset defaults for training */
  double *led_dir;           /* [n_led][3], rig frame */
  double *cam_dir;           /* [n_cam][3], rig frame */
  double *rot_deg;           /* [n_rot] */
} btf_rig_t;

/* Parameters a preset file gives; btf_rig_build turns them into directions. */
typedef struct btf_rig_params {
  char name[BTF_NAME_MAX];
  int n_led, n_cam, n_rot;
  int width, height;
  int rank_c, dims_d;
  int led_rings;             /* 0: choose automatically */
  double led_max_incl_deg;   /* inclination of the lowest ring */
  double cam_min_incl_deg, cam_max_incl_deg;
  double rot_step_deg;       /* rotations at 0, step, 2*step, ... */
} btf_rig_params_t;

/* Fills p with the built-in values of preset "tiny", "small" or "paper". */
int btf_rig_params_preset(btf_rig_params_t *p, const char *name, btf_error_t *err);
int btf_rig_build(btf_rig_t *rig, const btf_rig_params_t *p, btf_error_t *err);
/* Convenience: params_preset + build. config/ can also load presets from files. */
int btf_rig_preset(btf_rig_t *rig, const char *name, btf_error_t *err);
/* Deep copy; dst must be zeroed or freed. */
int btf_rig_copy(btf_rig_t *dst, const btf_rig_t *src);
void btf_rig_free(btf_rig_t *rig);
/* 1 if equal geometry (counts, sizes, directions to 1e-9). */
int btf_rig_equal(const btf_rig_t *a, const btf_rig_t *b);

static inline int btf_rig_n_lv(const btf_rig_t *r) { return r->n_rot * r->n_cam * r->n_led; }
static inline int btf_rig_n_tx(const btf_rig_t *r) { return r->width * r->height * 3; }
static inline int btf_rig_n_view(const btf_rig_t *r) { return r->n_rot * r->n_cam; }
static inline int btf_rig_lv(const btf_rig_t *r, int rot, int cam, int led) {
  return (rot * r->n_cam + cam) * r->n_led + led;
}
static inline void btf_rig_lv_split(const btf_rig_t *r, int lv, int *rot, int *cam, int *led) {
  *led = lv % r->n_led;
  *cam = (lv / r->n_led) % r->n_cam;
  *rot = lv / (r->n_led * r->n_cam);
}
static inline int btf_rig_col(const btf_rig_t *r, int x, int y, int ch) {
  return (y * r->width + x) * 3 + ch;
}
/* LEDs whose inclinations differ by at most this lie on one ring: the arc
 * codes (patterns.h) and the log fit's default lambda (solver.h) agree on
 * what a ring is. */
#define BTF_RIG_RING_TOL_DEG 0.5
/* Inclination of LED led from the dome's zenith, radians (rig frame). */
double btf_rig_led_incl(const btf_rig_t *r, int led);
/* Light and view directions of (rot, cam, led) in the sample frame. */
void btf_rig_light_dir(const btf_rig_t *r, int rot, int led, double out[3]);
void btf_rig_view_dir(const btf_rig_t *r, int rot, int cam, double out[3]);
/* A stable 64-bit fingerprint of the geometry (FNV-1a over counts and
 * directions rounded to 1e-9), printed as 16 hex digits by schedules. */
uint64_t btf_rig_fingerprint(const btf_rig_t *r);

/* JSON text of the geometry (btf.json's "rig" object); caller frees. */
char *btf_rig_to_json(const btf_rig_t *r);
int btf_rig_from_json(btf_rig_t *r, const char *json, btf_error_t *err);

/* ---- dense BTF in memory ------------------------------------------------ */
typedef struct btf_data {
  btf_rig_t rig;
  int n_lv, n_tx;
  float *m;                  /* n_lv * n_tx, row-major, 64-byte aligned */
  char name[BTF_NAME_MAX];
  char *provenance_json;     /* may be NULL; owned */
} btf_data_t;
int btf_data_alloc(btf_data_t *b, const btf_rig_t *rig, const char *name);
void btf_data_free(btf_data_t *b);
static inline float *btf_data_view(btf_data_t *b, int rot, int cam) {
  return b->m + (size_t)btf_rig_lv(&b->rig, rot, cam, 0) * b->n_tx;
}

/* k-th smallest of a[0..n) (0-based), reordering a; n >= 1, all finite.
 * Median-of-three quickselect: runs of equal keys (zeros in dark rows)
 * stay O(n). btf_median_inplace_f averages the two middle values for even
 * n; NaN for n = 0. */
float btf_kth_f(float *a, size_t n, size_t k);
double btf_median_inplace_f(float *a, size_t n);
/* Median of n floats (copies; non-finite entries ignored). NaN if none or
 * out of memory. */
double btf_median_f(const float *x, size_t n);

/* 64-byte aligned allocation (for BLAS); 2 MB aligned and advised for
 * transparent huge pages from 2 MB up. Free with btf_free. NULL on failure. */
void *btf_alloc(size_t bytes);
void *btf_calloc(size_t n, size_t size);
void btf_free(void *p);

/* ---- stored BTF directory (DESIGN §3) ------------------------------------
 * NAME.btf.d/btf.json + views/r{RR}_c{CC}.exr with channels L{lll}.{R,G,B}.
 * A writer writes each view to a temporary file and renames it; btf.json is
 * written last (temporary + fsync + rename), so a directory without btf.json
 * is incomplete and is refused by the reader.
 */
enum btf_pixel { BTF_PIXEL_HALF = 1, BTF_PIXEL_FLOAT = 2 };
typedef struct btf_store btf_store_t;
/* provenance_json: a JSON object text (may be NULL) stored under "provenance". */
int btf_store_create(const char *dir, const btf_rig_t *rig, int pixel,
                     const char *name, const char *provenance_json,
                     btf_store_t **out, btf_error_t *err);
/* block: n_led x n_tx floats, rows = led, as in btf_data_view. */
int btf_store_write_view(btf_store_t *s, int rot, int cam, const float *block,
                         btf_error_t *err);
/* Finalises (writes btf.json once every view was written) and frees.
 * Returns an error and leaves no btf.json if views are missing. */
int btf_store_close(btf_store_t *s, btf_error_t *err);
/* Frees without finalising (the directory stays incomplete). */
void btf_store_discard(btf_store_t *s);
int btf_store_open(const char *dir, btf_store_t **out, btf_error_t *err);
const btf_rig_t *btf_store_rig(const btf_store_t *s);
const char *btf_store_name(const btf_store_t *s);
const char *btf_store_provenance(const btf_store_t *s); /* JSON text or NULL */
int btf_store_pixel(const btf_store_t *s);
int btf_store_read_view(btf_store_t *s, int rot, int cam, float *block,
                        btf_error_t *err);
/* Reads a whole stored BTF into memory. */
int btf_store_load(const char *dir, btf_data_t *out, btf_error_t *err);
/* Sets provenance[key] = json_text (a JSON value) in a complete store's
 * btf.json, rewritten atomically (what was learnt after the views were
 * written: btf import's inspection). */
int btf_store_amend_provenance(const char *dir, const char *key, const char *json_text,
                               btf_error_t *err);
/* Writes a whole in-memory BTF. */
int btf_store_save(const char *dir, const btf_data_t *b, int pixel, btf_error_t *err);

/* ---- inspection (inspect.c): what measured data holds ---------------------
 * Counts what a fit must not take at face value, for btf info, btf import's
 * provenance and btf train's log. Every count is of
 * float entries (one LED, texel and channel). A view is flagged dead when
 * its median is below BTF_INSPECT_DEAD x its darker neighbour's (the same
 * camera one rotation either way; one rotation: the adjacent cameras), and
 * scaled when it is below 1 / BTF_INSPECT_SCALE x that without being dead,
 * or above BTF_INSPECT_SCALE x its brighter neighbour's. An entry is hot
 * above BTF_INSPECT_HOT x the data's 1 - 1e-4 quantile (of a strided sample of at most 1e6 positive entries:
 * exact for a BTF that small). Nothing is changed: the policy for each is
 * the reader's (docs). */
#define BTF_INSPECT_DEAD 1e-3
#define BTF_INSPECT_SCALE 30.0
#define BTF_INSPECT_HOT 100.0
#define BTF_INSPECT_MAX_FLAGGED 256 /* beyond `paper`'s 132 views: every one can be named */
typedef struct btf_inspect {
  long long entries, nan, inf, negative, zero, hot;
  double median;           /* of the positive finite entries */
  double high;             /* their 1 - 1e-4 quantile */
  double hot_at;           /* BTF_INSPECT_HOT x high: above it an entry is hot (Inf: none) */
  double neg_median_rel, neg_max_rel; /* |negative| / median: median and max (NaN: none) */
  int views, dead_views, scaled_views;
  int n_cam;               /* the rig's, so a view index names rRR_cCC */
  int n_flagged;           /* the first BTF_INSPECT_MAX_FLAGGED flagged views */
  int flagged[BTF_INSPECT_MAX_FLAGGED];   /* rot * n_cam + cam */
  double flagged_ratio[BTF_INSPECT_MAX_FLAGGED]; /* its median over its neighbour's */
  int worst_view;          /* the view furthest from its neighbours (-1: none) */
  double worst_ratio;
} btf_inspect_t;
int btf_inspect_data(const btf_data_t *b, btf_inspect_t *out, btf_error_t *err);
/* A stored BTF, read view by view twice (never whole in memory). */
int btf_inspect_store(const char *dir, btf_inspect_t *out, btf_error_t *err);
/* Marks (1) the rows of every flagged view in mask (n_lv bytes; others 0):
 * the fits leave them out (docs/data.md). Only the first
 * BTF_INSPECT_MAX_FLAGGED flagged views are named; the fits' weight model
 * rejects the rest entry by entry. Returns the number of views marked. */
int btf_inspect_row_mask(const btf_inspect_t *o, const btf_rig_t *rig, unsigned char *mask);
/* 1 when anything above is flagged (non-finite, negative, hot, a view). */
int btf_inspect_flawed(const btf_inspect_t *o);
/* JSON object text (caller frees; NULL on no memory); views named rRR_cCC. */
char *btf_inspect_json(const btf_inspect_t *o);
/* Inspects a loaded material and says on report (NULL: nothing) what it
 * found, one line; a flawed one also warns in the log, always. *out (may be
 * NULL) gets the counts. Returns them as JSON text (caller frees), NULL
 * when the inspection failed (said on report). */
char *btf_inspect_report(const btf_data_t *b, const char *who, FILE *report, btf_inspect_t *out);
/* provenance.noise_floor of a stored BTF (btf import --noise-floor), 0 if
 * none or not a positive number. */
double btf_data_noise_floor(const btf_data_t *b);
/* 1 for a measured BTF (btf import's provenance names its importer), 0 for
 * one btf synth rendered: clean by construction. */
int btf_data_measured(const btf_data_t *b);

/* UTIA/Bonn import: src holds tv{tv}_pv{pv}/tl{tl}_pl{pl}_tv{tv}_pv{pv}.exr
 * (angles in degrees, RGB images all of one size). Every view folder must hold
 * the same set of light directions. Streams view by view into dst. */
int btf_import_utia(const char *src, const char *dst, int pixel,
                    btf_error_t *err);

/* A database is a directory of NAME.btf.d entries. The class of an entry is
 * its name up to the last '-' ("leather-03" -> "leather"). */
typedef struct btf_db {
  int n;
  char **name;   /* "leather-03" */
  char **path;   /* "DIR/leather-03.btf.d" */
} btf_db_t;
/* Lists complete entries (with btf.json), sorted by name; cls (NULL: any)
 * keeps one class, exclude (NULL-terminated list) drops names. */
int btf_db_list(const char *dir, const char *cls, const char *const *exclude, btf_db_t *db,
                btf_error_t *err);
void btf_db_free(btf_db_t *db);
/* "leather-03" -> "leather" into buf. */
void btf_db_class_of(const char *name, char *buf, size_t n);

/* ---- factorised BTF (DESIGN §3) ------------------------------------------
 * One multi-part EXR. Part "basis": width d, height n_lv, channel "U" FLOAT,
 * attribute "sigma" (float vector, d), "geometry" (JSON string). Part
 * "coefficients" (results only): width x height, channels c{kkkk}.{R,G,B}.
 * B^ = U V with V[k][col] for col = (y*width+x)*3+ch.
 */
typedef struct btf_factor {
  btf_rig_t rig;
  int n_lv, d;
  float *U;                  /* n_lv * d, row-major */
  float *sigma;              /* d */
  float *V;                  /* d * n_tx row-major, or NULL for a bare basis */
  int n_tx;
  char *meta_json;           /* optional JSON object text, stored as "meta" */
} btf_factor_t;
int btf_factor_alloc(btf_factor_t *f, const btf_rig_t *rig, int d, int with_coef);
void btf_factor_free(btf_factor_t *f);
/* Written to PATH.tmp, fsynced and renamed onto path. */
int btf_factor_write(const char *path, const btf_factor_t *f, btf_error_t *err);
int btf_factor_read(const char *path, btf_factor_t *f, btf_error_t *err);

/* Small helpers shared by the file writers. */
int btf_mkdir_p(const char *path, btf_error_t *err);
int btf_fsync_path(const char *path);       /* fsync a file or directory */
/* text to PATH.tmp, fsynced and renamed onto path: a reader sees the old
 * file or the whole new one. */
int btf_write_text_atomic(const char *path, const char *text, btf_error_t *err);
int btf_path_exists(const char *path);
/* FNV-1a, 64-bit, over n bytes, continuing from h (BTF_FNV1A_BASIS to
 * start): the hash of every fingerprint and checksum in btfd. */
#define BTF_FNV1A_BASIS 0xcbf29ce484222325ULL
uint64_t btf_fnv1a(uint64_t h, const void *p, size_t n);


/* ---- HDR merge of an exposure bracket (core/hdr.c) -----------------------
 * A bracket is n_exp raw frames (uint16 DN, n_px pixels each, frame k at
 * raw + k * n_px) of one scene at exposures exposure_s[k]. Per sample the
 * radiance estimate is L_k = ((dn - black) * gain - dark * t_k) / (scale * t_k)
 * with predicted variance (scale L t_k + dark t_k + read^2 + gain^2/12) /
 * (scale t_k)^2 (shot + dark shot + read + quantisation, in electrons). The
 * merge is the inverse-variance weighted mean, the variance evaluated at the
 * pooled estimate (not at the sample's own value, which would bias the
 * weights towards samples that came out low). core knows nothing of the
 * camera simulator: the caller passes the noise parameters.
 */
typedef struct btf_hdr_noise {
  double gain_e_per_dn;
  double read_noise_e;
  double black_dn;
  double dark_e_per_s;
  double scale_e_per_s;   /* electrons per second per unit radiance */
  double sat_dn;          /* a sample with dn >= sat_dn is saturated, never used */
  double min_signal_e;    /* samples predicted below this signal are "near zero" */
  double min_snr;         /* merged radiance / sd below this: flagged dark */
} btf_hdr_noise_t;

enum btf_hdr_flag {
  BTF_HDR_OK = 0,
  BTF_HDR_SATURATED = 1,  /* every sample saturated */
  BTF_HDR_DARK = 2        /* merged SNR < min_snr: indistinguishable from 0 */
};

/* Merges per pixel into radiance[n_px] (and variance[n_px], flags[n_px] when
 * non-NULL). Samples with dn >= sat_dn are excluded; so is a sample whose
 * predicted signal (scale * L * t_k) is below min_signal_e, except the longest
 * unsaturated one, so a pixel always keeps its best sample.
 *  - All samples saturated: flags = BTF_HDR_SATURATED, radiance = the lower
 *    bound the shortest exposure gives (the radiance at which it reaches
 *    sat_dn), variance = +INFINITY.
 *  - Merged radiance < min_snr * sd: flags = BTF_HDR_DARK, radiance = the
 *    estimate (unbiased, may be <= 0), variance = its variance.
 * Valid pixels are exactly those with flags == BTF_HDR_OK. Returns 0 or
 * BTF_EINVAL (bad parameters or exposures). */
int btf_hdr_merge(const btf_hdr_noise_t *nz, int n_exp, const double *exposure_s,
                  const uint16_t *raw, size_t n_px, float *radiance, float *variance,
                  uint8_t *flags, btf_error_t *err);
/* The merge's SD at zero radiance for this bracket, in radiance units: the
 * noise floor of the frame (the fits' floor for its dark readings). At zero
 * signal only the longest exposure t is used (the others are "near zero"),
 * so it is sqrt(dark t + read^2 + gain^2/12) / (scale t). NaN for bad
 * arguments. */
double btf_hdr_zero_sd(const btf_hdr_noise_t *nz, int n_exp, const double *exposure_s);

/* ---- merged sample frames (core/frames.c) --------------------------------
 * What a scan captures, one file per schedule step: the HDR-merged images of
 * all n_cam cameras for one sample (rotation, pattern). The daemon's spool
 * and `btf simulate --out DIR` write the same files, DIR/s{NNNNN}.exr with
 * NNNNN the step index, so `btf reconstruct --frames DIR` reads either.
 * File: one EXR part, width x height, channels c{CC}.R/G/B (FLOAT radiance)
 * and c{CC}.F (FLOAT: the pixel's three btf_hdr_flags packed as
 * fR + 4 fG + 16 fB, 0 = all valid; flags[] holds them per channel), attribute
 * "frame" (JSON string: step, rot, pat, rig_time_s, exposures_s[],
 * schedule_fp, checksum as 16 hex digits; optional applied_unix_s and
 * shot_unix_s, written only when > 0, and noise_sd[n_cam], written when
 * recorded). checksum = FNV-1a 64 over the
 * radiance then the flag bytes. Written to PATH.tmp, fsynced, renamed and
 * the directory fsynced: a file that exists under its final name is whole.
 * The reader recomputes the checksum: a mismatch is BTF_EFORMAT. */
#define BTF_FRAME_CAM_MAX 100 /* two-digit camera index in the channel names */
typedef struct btf_frame {
  int step, rot, pat;
  int n_cam, width, height;    /* n_tx = width * height * 3 per camera */
  float *radiance;             /* n_cam * n_tx, camera-major */
  uint8_t *flags;              /* n_cam * n_tx, btf_hdr_flag (0 valid) */
  double rig_time_s;           /* rig time at the end of the step, from scan start */
  int n_exp;
  double exposures_s[16];
  uint64_t schedule_fp;        /* btf_sched fingerprint of the schedule it belongs to */
  uint64_t checksum;           /* set by write and read */
  /* Wall clock (CLOCK_REALTIME, Unix seconds) when the step's pattern was
   * confirmed applied and when its first trigger was issued; 0 = not
   * recorded (offline simulation). They let a dry run be checked against a
   * device's own log (the emulator's timestamps). */
  double applied_unix_s, shot_unix_s;
  /* Per camera, the merge's SD at zero radiance (btf_hdr_zero_sd): the
   * floor the fits give the frame's dark readings. 0 = not recorded (a
   * frame from before it was), and the fits fall back to their eps. */
  float noise_sd[BTF_FRAME_CAM_MAX];
} btf_frame_t;
int btf_frame_alloc(btf_frame_t *f, int n_cam, int width, int height);
void btf_frame_free(btf_frame_t *f);
uint64_t btf_frame_checksum(const btf_frame_t *f);
/* "DIR/s%05d.exr" into buf. */
void btf_frame_path(char *buf, size_t n, const char *dir, int step);
int btf_frame_write(const char *path, btf_frame_t *f, btf_error_t *err);
int btf_frame_read(const char *path, btf_frame_t *f, btf_error_t *err);
/* The dead-camera rule (docs/data.md): camera c's image is dead when at
 * least BTF_FRAME_DEAD_DARK of its entries are flagged BTF_HDR_DARK while
 * the other cameras' median fraction is at most BTF_FRAME_LIVE_DARK (a dead
 * sensor or a lens cap: auto exposure gives a live image's low quantile its
 * target SNR, so a live one is dark in well under 1%). dead[c] = 1 for those
 * (n_cam bytes), frac[c] each camera's dark fraction and others[c] (for
 * the cameras dark enough to be judged) the other cameras' median fraction
 * (either may be NULL). Returns how many; 0 with fewer than 2 cameras.
 * btfd's solver thread and btf reconstruct leave those images out of the
 * fit. */
#define BTF_FRAME_DEAD_DARK 0.95
#define BTF_FRAME_LIVE_DARK 0.5
int btf_frame_dead_cameras(const btf_frame_t *f, unsigned char *dead, float *frac,
                           float *others);

/* ---- pictures (core/image.c, libpng) --------------------------------------
 * Tone mapping for people to look at, one rule for every picture (previews,
 * `btf render`, the eval's side-by-side images), the same curve as the PSNR
 * metric (solver/metrics.c): y = max(v, 0) * exposure, t = (y/(1+y))^(1/2.2),
 * 8 bit. The metric uses exposure = 1 / (4 median(truth)); pass the same to
 * compare pictures. Non-finite input is drawn as 0. */
void btf_tonemap_srgb8(const float *rgb, size_t n_px, double exposure, uint8_t *out);
/* Relative error as a colour: log10(rel) from -3 to 0 on a dark-to-light
 * ramp (black, blue, red, yellow, white), which the eye reads in order
 * without a legend; rel <= 1e-3 is black, rel >= 1 and NaN white. */
void btf_heat_rgb8(double rel, uint8_t px[3]);
/* The relative-error map of an estimate of an RGB image: per pixel the mean
 * over its channels of |est - truth| / max(truth, eps), eps = 1e-3 x the
 * median of truth (the metrics' floor; 1e-3 if that median is not > 0), as
 * btf_heat_rgb8. n_px pixels of 3 floats each. */
void btf_relerr_heat_rgb8(const float *truth, const float *est, size_t n_px, uint8_t *out);
/* Writes an 8-bit RGB PNG (rows top first), via PATH.tmp + rename. */
int btf_png_write_rgb8(const char *path, const uint8_t *rgb, int width, int height,
                       btf_error_t *err);
/* The same PNG into memory (*out, *len; free *out), for a server's reply. */
int btf_png_encode_rgb8(const uint8_t *rgb, int width, int height, uint8_t **out, size_t *len,
                        btf_error_t *err);

#endif
