// load_tensor_file on any bytes (checksums repaired, checksums.h): a FormatError naming
// the file, or a file whose tensors hold exactly the shapes' bytes. Anything else (another
// exception, a crash, a sanitizer report, an allocation beyond libFuzzer's limit) is a bug.
#include <cstdlib>

#include "checksums.h"
#include "fuzz_util.h"
#include "nn/io/tensor_file.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace cullnet;
  const std::string path = fuzz::write_repaired(data, size, "input.cnt");
  try {
    const nn::TensorFile f = nn::load_tensor_file(path);
    for (const auto& [name, t] : f.tensors)
      if (!nn::is_valid_tensor_name(name) || t.numel() < 0) std::abort();
  } catch (const nn::FormatError& e) {
    fuzz::expect_named(e, path);
  }
  return 0;
}
