/* The rows of a results table as CSV text, as numpy.savetxt(fmt="%.<digits>g", delimiter=",") writes them.
 *
 * C's printf rounds correctly, as Python's %-formatting does, so a finite double gives the same digits; the
 * two differ only where Python writes every NaN as "nan" (glibc writes "-nan" for a negative one), handled
 * here. A locale whose decimal point is not '.' is refused (-2): the caller formats in Python then.
 */
#include <locale.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* Longest "%.17g" of a double: sign, 17 digits, point, "e-308": 24 characters; and a separator. */
#define CELL_MAX 26

/* Format rows [0, rows) of the C-contiguous rows x cols table at data into out (capacity bytes), each row
 * ending in '\n'. Returns the bytes written; -1 if capacity < rows * cols * CELL_MAX; -2 for a locale
 * whose decimal point is not '.'; -3 for digits outside 1..17. */
int64_t format_rows(const double *data, int64_t rows, int64_t cols, int32_t digits, char *out,
                    int64_t capacity) {
    if (digits < 1 || digits > 17) return -3;
    if (rows < 0 || cols < 1 || capacity / CELL_MAX / cols < rows) return -1;
    const char *point = localeconv()->decimal_point;
    if (point == NULL || strcmp(point, ".") != 0) return -2;
    char *p = out;
    for (int64_t r = 0; r < rows; ++r) {
        const double *row = data + r * cols;
        for (int64_t c = 0; c < cols; ++c) {
            double v = row[c];
            if (isnan(v)) {
                memcpy(p, "nan", 3);
                p += 3;
            } else {
                p += snprintf(p, CELL_MAX, "%.*g", (int)digits, v);
            }
            *p++ = c + 1 < cols ? ',' : '\n';
        }
    }
    return (int64_t)(p - out);
}
