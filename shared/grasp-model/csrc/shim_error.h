// How the C++ shims report a failure to Rust: the call returns null (or false) and the
// exception's message is copied, NUL-terminated, into the caller's buffer.
#pragma once

#include <cstddef>
#include <cstring>

namespace grasp_shim {

inline void set_error(char* err, size_t err_len, const char* what) {
  if (err_len == 0) return;
  std::strncpy(err, what, err_len - 1);
  err[err_len - 1] = '\0';
}

}  // namespace grasp_shim
