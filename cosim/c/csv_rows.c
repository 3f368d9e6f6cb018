/* The rows of a results table as CSV text, as numpy.savetxt(fmt="%.<digits>g", delimiter=",") writes them.
 *
 * Each value is written as C's "%.<digits>g" writes it: the decimal digits of the exact value of the double,
 * rounded half to even (glibc's printf and Python's %-formatting both round correctly, so a finite double gives
 * the same text in both); every NaN is "nan" (glibc writes "-nan" for a negative one, Python "nan"). glibc
 * computes those digits in multiple precision (0.3-0.9 us a value here); format_g below computes them with one
 * 53 x 128-bit product, and falls back to snprintf for the values it cannot prove it rounds right. A locale
 * whose decimal point is not '.' is refused (-2): the caller formats in Python then.
 */
#include <locale.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* Longest "%.17g" of a double: sign, 17 digits, point, "e-308": 24 characters; and a separator. */
#define CELL_MAX 26

/* -- powers of ten ------------------------------------------------------------------------------------------
 *
 * For each q in [POW10_MIN, POW10_MAX], 10^q ~ T * 2^s with T = floor(10^q / 2^s), 2^127 <= T < 2^128: the
 * 128 leading bits of 10^q, truncated. T is exact (10^q == T * 2^s) for q in [0, 55] (5^q < 2^128), else
 * 0 < 10^q / 2^s - T < 1. The table is computed once when the library is loaded (a constructor: it runs before
 * dlopen returns, so before any call, in one thread), exactly, in integer arithmetic: 10^q for q >= 0 by
 * multiplying by 10, floor(2^BIG_SCALE / 10^p) for q = -p < 0 by dividing by 10 (floor(floor(a / b) / c) ==
 * floor(a / (b c)) for positive integers, so the repeated truncating divisions give the exact quotient), each
 * then truncated to its 128 leading bits. tests/test_csv_format.py checks every entry against Python's integers.
 * Computing it here rather than generating a source file keeps nothing to regenerate or keep in step.
 */

/* q = digits - 1 - k for the estimate k of floor(log10 |v|), in [-324, 307], and digits in [1, 17]. */
#define POW10_MIN (-307)
#define POW10_MAX 340
#define BIG_LIMBS 40   /* 32-bit limbs: 1280 bits, above 10^340 (< 2^1130) and 2^BIG_SCALE */
#define BIG_SCALE 1184 /* floor(2^BIG_SCALE / 10^307) >= 2^164: at least 128 significant bits */

typedef struct {
    uint64_t hi, lo; /* T = hi * 2^64 + lo */
    int32_t binary_exponent; /* s */
    int32_t exact;
} power_of_ten;

static power_of_ten pow10_table[POW10_MAX - POW10_MIN + 1];

/* floor(b / 2^pos) mod 2^32 for a number b of BIG_LIMBS limbs; pos may be negative (b * 2^-pos). */
static uint32_t big_window(const uint32_t *b, int pos) {
    int limb = pos >= 0 ? pos / 32 : -((-pos + 31) / 32);
    int shift = pos - 32 * limb;
    uint64_t lo = limb >= 0 && limb < BIG_LIMBS ? b[limb] : 0;
    uint64_t hi = limb + 1 >= 0 && limb + 1 < BIG_LIMBS ? b[limb + 1] : 0;
    return (uint32_t)(((hi << 32) | lo) >> shift);
}

/* The entry of b * 2^scale (b > 0): its 128 leading bits and whether any bit below them is set. */
static power_of_ten big_leading_bits(const uint32_t *b, int scale) {
    int top = BIG_LIMBS - 1;
    while (b[top] == 0) --top;
    int length = 32 * top;
    for (uint32_t t = b[top]; t != 0; t >>= 1) ++length;
    int low = length - 128; /* bit index of T's lowest bit in b */
    power_of_ten entry;
    entry.hi = (uint64_t)big_window(b, low + 96) << 32 | big_window(b, low + 64);
    entry.lo = (uint64_t)big_window(b, low + 32) << 32 | big_window(b, low);
    entry.binary_exponent = low + scale;
    entry.exact = 1;
    for (int i = 0; i < low / 32; ++i) entry.exact &= b[i] == 0;
    if (low > 0 && low % 32 != 0) entry.exact &= (b[low / 32] & (((uint32_t)1 << (low % 32)) - 1)) == 0;
    return entry;
}

__attribute__((constructor)) static void build_pow10_table(void) {
    uint32_t b[BIG_LIMBS] = {1};
    for (int q = 0; q <= POW10_MAX; ++q) {
        pow10_table[q - POW10_MIN] = big_leading_bits(b, 0);
        uint64_t carry = 0;
        for (int i = 0; i < BIG_LIMBS; ++i) {
            uint64_t t = (uint64_t)b[i] * 10 + carry;
            b[i] = (uint32_t)t;
            carry = t >> 32;
        }
    }
    memset(b, 0, sizeof b);
    b[BIG_SCALE / 32] = (uint32_t)1 << (BIG_SCALE % 32);
    for (int p = 1; p <= -POW10_MIN; ++p) {
        uint64_t remainder = 0;
        for (int i = BIG_LIMBS - 1; i >= 0; --i) {
            uint64_t t = remainder << 32 | b[i];
            b[i] = (uint32_t)(t / 10);
            remainder = t % 10;
        }
        pow10_table[-p - POW10_MIN] = big_leading_bits(b, -BIG_SCALE);
    }
}

/* The table entry of 10^q, for the tests: writes T (hi, lo) to t and s to binary_exponent; returns whether T is
 * exact, or -1 for q outside the table. */
int32_t csv_power_of_ten(int32_t q, uint64_t *t, int32_t *binary_exponent) {
    if (q < POW10_MIN || q > POW10_MAX) return -1;
    const power_of_ten *entry = &pow10_table[q - POW10_MIN];
    t[0] = entry->hi;
    t[1] = entry->lo;
    *binary_exponent = entry->binary_exponent;
    return entry->exact;
}

/* -- one value --------------------------------------------------------------------------------------------- */

static const uint64_t pow10_u64[19] = {
    1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull, 1000000ull, 10000000ull, 100000000ull, 1000000000ull,
    10000000000ull, 100000000000ull, 1000000000000ull, 10000000000000ull, 100000000000000ull,
    1000000000000000ull, 10000000000000000ull, 100000000000000000ull, 1000000000000000000ull};

static inline void multiply_64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo) {
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t middle = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);
    *lo = middle << 32 | (p00 & 0xffffffffu);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (middle >> 32);
}

/* floor(w / 2^pos) mod 2^64 for the 192-bit w (w[0] least significant), 0 <= pos < 192. */
static inline uint64_t bits_from(const uint64_t *w, int pos) {
    int limb = pos / 64, shift = pos % 64;
    uint64_t r = w[limb] >> shift;
    if (shift != 0 && limb < 2) r |= w[limb + 1] << (64 - shift);
    return r;
}

/* Whether w mod 2^pos != 0, 0 <= pos < 192. */
static inline int bits_below(const uint64_t *w, int pos) {
    int limb = pos / 64, shift = pos % 64;
    for (int i = 0; i < limb; ++i)
        if (w[i] != 0) return 1;
    return shift != 0 && (w[limb] << (64 - shift)) != 0;
}

static const char digit_pairs[201] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839404142434445464748495"
    "0515253545556575859606162636465666768697071727374757677787980818283848586878889909192939495969798990";

/* x < 10^8 as 8 digits. */
static inline void write_digits_8(char *p, uint32_t x) {
    uint32_t high = x / 10000, low = x % 10000;
    memcpy(p, digit_pairs + 2 * (high / 100), 2);
    memcpy(p + 2, digit_pairs + 2 * (high % 100), 2);
    memcpy(p + 4, digit_pairs + 2 * (low / 100), 2);
    memcpy(p + 6, digit_pairs + 2 * (low % 100), 2);
}

/* d < 10^17 as 17 digits. */
static inline void write_digits_17(char *p, uint64_t d) {
    uint32_t high = (uint32_t)(d / 100000000), low = (uint32_t)(d % 100000000);
    *p = (char)('0' + high / 100000000);
    write_digits_8(p + 1, high % 100000000);
    write_digits_8(p + 9, low);
}

static char *write_exponent(char *p, int x) {
    *p++ = 'e';
    *p++ = x < 0 ? '-' : '+';
    if (x < 0) x = -x;
    if (x >= 100) {
        *p++ = (char)('0' + x / 100);
        x %= 100;
    }
    *p++ = (char)('0' + x / 10);
    *p++ = (char)('0' + x % 10);
    return p;
}

/* The "%.<digits>g" text of the finite or infinite (not NaN) v at p; the end of the text, or NULL when the
 * rounding could not be decided here: the caller writes the value with snprintf at p then (over the sign).
 *
 * |v| = m 2^e with 2^52 <= m < 2^53. With k = floor(log10 |v|) the digits are D = round(|v| 10^q), q = digits-1-k,
 * 10^(digits-1) <= D <= 10^digits (D == 10^digits: rounded up into the next decade, D = 10^(digits-1), k + 1).
 * k is first estimated as floor(e2 log10 2) for 2^e2 <= |v| < 2^(e2 + 1): k or k - 1, so that x = |v| 10^q is in
 * [10^(digits-1), 10^(digits+1)); x >= 10^digits means the estimate was k - 1 and D = round(x / 10).
 *
 * With 10^q ~ T 2^s (the table) the product P = m T is x 2^sh, sh = -(e + s): its bits above sh are the integer
 * part I of x, the 64 below its fraction f (in units of 2^-64), the rest r (zero or not).
 *
 * The error bound: if T is exact, P is exact. Else 0 < 10^q / 2^s - T < 1, so the exact product exceeds P by
 * more than 0 and less than m < 2^53 units of P, less than 2^(117 - sh) <= 1 unit of f (sh >= 117, checked; it is
 * 123..126 for 17 digits, up to 179 for 1). The exact x is then above I + f 2^-64 and below I + (f + 2) 2^-64:
 * f >= 2^63 rounds up and f <= 2^63 - 2 rounds down for certain (if f is all ones the exact x may be I + 1 and a
 * hair, which rounds up too); f == 2^63 - 1 is too close to the half to tell (about one value in 2^64): NULL.
 * Likewise for x / 10 with the last digit i of I: i >= 5 up, i <= 3 down, i == 4 down unless f is all ones
 * (NULL). If T is exact, f and r decide: above the half up, below down, exactly the half to even.
 *
 * For 17 digits an exact half always has an exact T: 2x (or 2x / 10) would be an odd integer in [2 10^16,
 * 2 10^17), and 2x = m 2^(e+1) 10^q is for q < 0 at most the odd part of m (< 2^53, too small), for q > 0 the
 * odd part of m times 5^q (so 5^q < 2 10^17, q <= 24, where T is exact). So with 17 digits only about one value
 * in 2^64 goes to snprintf; with fewer an exact half can have an inexact T (2^54 + 516 to 14 digits): snprintf.
 */
static char *format_g(char *p, double v, int digits) {
    uint64_t bits;
    memcpy(&bits, &v, sizeof bits);
    if (bits >> 63) *p++ = '-';
    int biased = (int)(bits >> 52 & 0x7ff);
    uint64_t m = bits & ((1ull << 52) - 1);
    if (biased == 0x7ff) {
        memcpy(p, "inf", 3);
        return p + 3;
    }
    if (biased == 0 && m == 0) {
        *p++ = '0';
        return p;
    }
    int e;
    if (biased == 0) {
        e = -1074;
        while (!(m >> 52)) {
            m <<= 1;
            --e;
        }
    } else {
        m |= 1ull << 52;
        e = biased - 1075;
    }
    int e2 = e + 52;
    /* 78913 / 2^18 is log10 2 rounded down, close enough that the floor is floor(e2 log10 2) for every e2 of a
     * double (checked for all of them); only an estimate of k: a wrong one is caught by the range test below. */
    int k = e2 >= 0 ? (e2 * 78913) >> 18 : -((-e2 * 78913 + (1 << 18) - 1) >> 18);
    int q = digits - 1 - k;
    if (q < POW10_MIN || q > POW10_MAX) return NULL;
    const power_of_ten *t = &pow10_table[q - POW10_MIN];
    int sh = -(e + t->binary_exponent);
    if (sh < 117 || sh > 191) return NULL;
    uint64_t w[3], a_hi, a_lo, b_hi, b_lo;
    multiply_64(m, t->lo, &a_hi, &a_lo);
    multiply_64(m, t->hi, &b_hi, &b_lo);
    w[0] = a_lo;
    w[1] = a_hi + b_lo;
    w[2] = b_hi + (w[1] < a_hi);
    uint64_t integer = bits_from(w, sh); /* P < 2^181: nothing above 2^64 */
    uint64_t f = bits_from(w, sh - 64);
    const uint64_t half = 1ull << 63;
    if (integer < pow10_u64[digits - 1] || integer >= pow10_u64[digits + 1]) return NULL;
    uint64_t d;
    int up;
    if (integer < pow10_u64[digits]) {
        if (t->exact)
            up = f > half || (f == half && (bits_below(w, sh - 64) || (integer & 1)));
        else if (f >= half)
            up = 1;
        else if (f <= half - 2)
            up = 0;
        else
            return NULL;
        d = integer + (uint64_t)up;
    } else {
        d = integer / 10;
        uint64_t last = integer % 10;
        ++k;
        if (t->exact)
            up = last > 5 || (last == 5 && (f != 0 || bits_below(w, sh - 64) || (d & 1)));
        else if (last == 4 && f == UINT64_MAX)
            return NULL;
        else
            up = last >= 5;
        d += (uint64_t)up;
    }
    if (d == pow10_u64[digits]) {
        d = pow10_u64[digits - 1];
        ++k;
    }
    char text[17];
    write_digits_17(text, d * pow10_u64[17 - digits]);
    int n = digits;
    while (n > 1 && text[n - 1] == '0') --n;
    if (k < -4 || k >= digits) {
        *p++ = text[0];
        if (n > 1) {
            *p++ = '.';
            memcpy(p, text + 1, (size_t)(n - 1));
            p += n - 1;
        }
        return write_exponent(p, k);
    }
    if (k < 0) {
        memcpy(p, "0.0000", (size_t)(1 - k));
        p += 1 - k;
        memcpy(p, text, (size_t)n);
        return p + n;
    }
    if (n <= k + 1) {
        memcpy(p, text, (size_t)n);
        memset(p + n, '0', (size_t)(k + 1 - n));
        return p + k + 1;
    }
    memcpy(p, text, (size_t)(k + 1));
    p += k + 1;
    *p++ = '.';
    memcpy(p, text + k + 1, (size_t)(n - k - 1));
    return p + n - k - 1;
}

/* -- rows --------------------------------------------------------------------------------------------------- */

static int64_t format_table(const double *data, int64_t rows, int64_t cols, int32_t digits, char *out,
                            int64_t capacity, int all_snprintf, int64_t *fallbacks) {
    if (digits < 1 || digits > 17) return -3;
    if (rows < 0 || cols < 1 || capacity / CELL_MAX / cols < rows) return -1;
    const char *point = localeconv()->decimal_point;
    if (point == NULL || strcmp(point, ".") != 0) return -2;
    char *p = out;
    for (int64_t r = 0; r < rows; ++r) {
        const double *row = data + r * cols;
        for (int64_t c = 0; c < cols; ++c) {
            double v = row[c];
            char *end;
            if (isnan(v)) {
                memcpy(p, "nan", 3);
                p += 3;
            } else if (!all_snprintf && (end = format_g(p, v, digits)) != NULL) {
                p = end;
            } else {
                p += snprintf(p, CELL_MAX, "%.*g", (int)digits, v);
                ++*fallbacks;
            }
            *p++ = c + 1 < cols ? ',' : '\n';
        }
    }
    return (int64_t)(p - out);
}

/* Format rows [0, rows) of the C-contiguous rows x cols table at data into out (capacity bytes), each row
 * ending in '\n'. Returns the bytes written; -1 if capacity < rows * cols * CELL_MAX; -2 for a locale
 * whose decimal point is not '.'; -3 for digits outside 1..17. */
int64_t format_rows(const double *data, int64_t rows, int64_t cols, int32_t digits, char *out,
                    int64_t capacity) {
    int64_t fallbacks = 0;
    return format_table(data, rows, cols, digits, out, capacity, 0, &fallbacks);
}

/* format_rows, adding to *fallbacks the number of values written by snprintf (those format_g left). */
int64_t format_rows_counting(const double *data, int64_t rows, int64_t cols, int32_t digits, char *out,
                             int64_t capacity, int64_t *fallbacks) {
    return format_table(data, rows, cols, digits, out, capacity, 0, fallbacks);
}

/* format_rows with every value written by snprintf: the reference (and the former formatter). */
int64_t format_rows_snprintf(const double *data, int64_t rows, int64_t cols, int32_t digits, char *out,
                             int64_t capacity) {
    int64_t fallbacks = 0;
    return format_table(data, rows, cols, digits, out, capacity, 1, &fallbacks);
}
