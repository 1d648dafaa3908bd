/* vectors.c: reader of the shared protocol test vectors (see vectors.h). */
#include "vectors.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int hexval(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

static int unescape(const char *s, unsigned char *out, size_t max, size_t *n)
{
    size_t k = 0;
    while (*s) {
        unsigned char c = (unsigned char)*s++;
        if (c == '\\') {
            char e = *s++;
            if (e == 'n') {
                c = '\n';
            } else if (e == 'r') {
                c = '\r';
            } else if (e == 't') {
                c = '\t';
            } else if (e == '\\') {
                c = '\\';
            } else if (e == 'x' && hexval(s[0]) >= 0 && hexval(s[1]) >= 0) {
                c = (unsigned char)(hexval(s[0]) * 16 + hexval(s[1]));
                s += 2;
            } else {
                return -1;
            }
        }
        if (k + 1 >= max) {
            return -1;
        }
        out[k++] = c;
    }
    out[k++] = '\n'; /* the implied final '\n' */
    *n = k;
    return 0;
}

int vectors_load(const char *path, vector_t **out)
{
    FILE *f = fopen(path, "r");
    char buf[1024];
    int count = 0;
    int cap = 64;
    int lineno = 0;
    vector_t *v;
    if (!f) {
        fprintf(stderr, "vectors: cannot open %s\n", path);
        return -1;
    }
    v = calloc((size_t)cap, sizeof *v);
    while (fgets(buf, sizeof buf, f)) {
        char *tab1, *tab2;
        size_t len = strlen(buf);
        lineno++;
        if (len && buf[len - 1] == '\n') {
            buf[--len] = 0;
        }
        if (len == 0 || buf[0] == '#') {
            continue;
        }
        tab1 = strchr(buf, '\t');
        tab2 = tab1 ? strchr(tab1 + 1, '\t') : NULL;
        if (!tab1 || !tab2) {
            fprintf(stderr, "%s:%d: expected KIND<TAB>LINE<TAB>EXPECT\n", path, lineno);
            fclose(f);
            free(v);
            return -1;
        }
        *tab1 = 0;
        *tab2 = 0;
        if (count == cap) {
            cap *= 2;
            v = realloc(v, (size_t)cap * sizeof *v);
        }
        memset(&v[count], 0, sizeof v[count]);
        v[count].lineno = lineno;
        snprintf(v[count].kind, sizeof v[count].kind, "%s", buf);
        snprintf(v[count].line_text, sizeof v[count].line_text, "%s", tab1 + 1);
        snprintf(v[count].expect, sizeof v[count].expect, "%s", tab2 + 1);
        if (unescape(tab1 + 1, v[count].bytes, sizeof v[count].bytes, &v[count].nbytes) != 0) {
            fprintf(stderr, "%s:%d: bad escape in LINE\n", path, lineno);
            fclose(f);
            free(v);
            return -1;
        }
        count++;
    }
    fclose(f);
    *out = v;
    return count;
}

int vectors_items(const char *expect, char *buf, size_t bufsize, char **items, int max_items)
{
    int n = 0;
    char *p;
    snprintf(buf, bufsize, "%s", expect);
    if (buf[0] == 0) {
        return 0;
    }
    p = buf;
    while (p && n < max_items) {
        char *sep = strstr(p, "; ");
        items[n++] = p;
        if (sep) {
            *sep = 0;
            p = sep + 2;
        } else {
            p = NULL;
        }
    }
    return n;
}
