/* Test harness for docs/board/fesrun_board.c: one command per line on stdin, one answer per line.
 *   E <type> <seq> <payload hex or ->   ->  the frame's hex (delimiter included)
 *   D <frame hex without delimiter>      ->  "<type> <seq> <payload hex or ->" or "ERR <code>"
 */
#include <stdio.h>
#include <string.h>
#include "fesrun_board.h"

static size_t unhex(const char *s, uint8_t *out)
{
    size_t n = 0;
    if (s[0] == '-')
        return 0;
    while (s[0] && s[1] && s[0] != '\n') {
        unsigned v;
        sscanf(s, "%2x", &v);
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static void puthex(const uint8_t *d, size_t n)
{
    if (n == 0)
        fputs("-", stdout);
    for (size_t i = 0; i < n; i++)
        printf("%02x", d[i]);
}

int main(void)
{
    char line[4096], arg[2048];
    uint8_t in[1024], out[1024];
    while (fgets(line, sizeof line, stdin)) {
        unsigned type, seq;
        if (line[0] == 'E' && sscanf(line + 2, "%u %u %2047s", &type, &seq, arg) == 3) {
            size_t n = unhex(arg, in);
            size_t m = fesrun_frame_encode((uint8_t)type, (uint16_t)seq, in, n, out);
            if (m == 0)
                fputs("ERR too-long", stdout);
            else
                puthex(out, m);
        } else if (line[0] == 'D' && sscanf(line + 2, "%2047s", arg) == 1) {
            size_t n = unhex(arg, in);
            uint8_t t;
            uint16_t s;
            long k = fesrun_frame_decode(in, n, &t, &s, out);
            if (k < 0)
                printf("ERR %ld", k);
            else {
                printf("%u %u ", t, s);
                puthex(out, (size_t)k);
            }
        }
        fputs("\n", stdout);
        fflush(stdout);
    }
    return 0;
}
