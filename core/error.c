/* error.c — error codes and messages.
 * Our codes are static strings, so btf_strerror never races; -errno goes
 * through strerror_r into a thread-local buffer (strerror itself is not
 * thread-safe, as libmodbus found). */
#include "core.h"

#include <stdarg.h>
#include <string.h>

static const char *const msgs[] = {
  "invalid argument",
  "out of memory",
  "input/output error",
  "bad file format",
  "numerical failure (NaN/Inf or ill-conditioned)",
  "not found",
  "not supported",
  "out of range",
  "mismatched geometry or sizes",
  "canceled",
  "timed out",
  "device error",
  "busy",
  "not valid in this state",
};

const char *btf_strerror(int code)
{
  static _Thread_local char buf[128];
  if (code == 0)
    return "success";
  if (code <= -(BTF_EBASE + 1) && code > BTF_ELAST)
    return msgs[-code - BTF_EBASE - 1];
  if (code < 0 && code > -BTF_EBASE) {
    /* GNU strerror_r may return a static string instead of filling buf. */
    const char *s = strerror_r(-code, buf, sizeof buf);
    return s ? s : "unknown system error";
  }
  snprintf(buf, sizeof buf, "unknown error %d", code);
  return buf;
}

int btf_error_set(btf_error_t *err, int code, const char *fmt, ...)
{
  if (err) {
    va_list ap;
    va_start(ap, fmt);
    err->code = code;
    vsnprintf(err->msg, sizeof err->msg, fmt, ap);
    va_end(ap);
  }
  return code;
}
