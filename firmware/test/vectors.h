/* vectors.h: reader of tests/vectors/protocol.txt, the protocol test
 * vectors shared with the Rust codec (format in the file's header). */
#ifndef VECTORS_H
#define VECTORS_H

#include <stddef.h>

#define VEC_MAX_BYTES 600
#define VEC_MAX_EXPECT 512

typedef struct {
    int lineno;
    char kind[32];
    unsigned char bytes[VEC_MAX_BYTES]; /* LINE unescaped, with the implied final '\n' */
    size_t nbytes;
    char line_text[VEC_MAX_BYTES];      /* LINE as written in the file */
    char expect[VEC_MAX_EXPECT];        /* EXPECT as written */
} vector_t;

/* Read all vectors; returns the count (>= 0) or -1 with a message on stderr. */
int vectors_load(const char *path, vector_t **out);

/* Split EXPECT into items at "; ". Returns the count; items point into buf. */
int vectors_items(const char *expect, char *buf, size_t bufsize, char **items, int max_items);

#endif
