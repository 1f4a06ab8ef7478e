/* The FMI 3.0 standard headers, for the FMI 3.0 front (hg_fmi3.c through hg_fmi2.h) and the
 * master's stepping loop (hg_loop.c).  fmi3FunctionTypes.h declares the two preemption callbacks
 * without a prototype (`void (*)()`): these headers only are read without -Wstrict-prototypes. */
#ifndef HG_FMI3_HEADERS_H
#define HG_FMI3_HEADERS_H
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wstrict-prototypes"
#endif
#include "fmi3Functions.h"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#endif
