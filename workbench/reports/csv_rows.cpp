// Rows of CSV text from numeric columns: the compiled path of ``reports.columns.write_columns``.
// Each value as printf's "%.<digits>g" would write it (std::to_chars with a precision is
// specified so), "nan" for any NaN, "inf" / "-inf"; values separated by commas, rows ended by
// '\n'.
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>

extern "C" {

// Rows k0 .. k0 + m - 1 of ncols columns (column j: values at columns[j][k * strides[j]]) into
// out (capacity cap bytes); returns the bytes written, or -1 if they would not fit.
int64_t wb_csv_rows(int64_t ncols, const double* const* columns, const int64_t* strides, int64_t k0,
                    int64_t m, int digits, char* out, int64_t cap) {
    char* p = out;
    char* const end = out + cap;
    for (int64_t k = k0; k < k0 + m; ++k) {
        for (int64_t j = 0; j < ncols; ++j) {
            const double v = columns[j][k * strides[j]];
            if (end - p < 32) return -1;
            if (std::isnan(v)) {
                std::memcpy(p, "nan", 3);
                p += 3;
            } else {
                p = std::to_chars(p, end, v, std::chars_format::general, digits).ptr;
            }
            *p++ = j + 1 < ncols ? ',' : '\n';
        }
    }
    return p - out;
}

}  // extern "C"
