// int8 convolutions through libtorch's quantized CPU kernels (fbgemm on x86, u8 activations
// times s8 weights with int32 sums), which tch does not wrap: the weights are packed once
// (`quantized::conv2d_prepack`, a TorchScript custom class held here as an IValue) and each
// call runs `quantized::conv2d_relu` with the layer's calibrated output scale. On CPUs without
// bf16 units this is the cheaper arithmetic the f32 path cannot reach (DESIGN.md, "Speed").
#include <ATen/ATen.h>
#include <ATen/Context.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/core/stack.h>

#include <exception>
#include <string>

#include "shim_error.h"

namespace {

using grasp_shim::set_error;

c10::OperatorHandle op(const char* name, const char* overload) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(name, overload);
}

// Drops what libtorch warns while it is installed.
struct Silent : c10::WarningHandler {
  void process(const c10::Warning&) override {}
};

}  // namespace

extern "C" {

// Selects fbgemm, libtorch's x86 int8 backend, for this process's quantized kernels. Returns
// false (with the reason in `err`) where this libtorch has none. Called once per process.
bool grasp_use_fbgemm(char* err, size_t err_len) {
  try {
    at::globalContext().setQEngine(at::QEngine::FBGEMM);
    // libtorch warns, once per process, that its quantized tensor creation functions are
    // deprecated in Python: a line on every run's stderr that says nothing to a user of this
    // tool. The warning is issued here, unseen, so that it is spent.
    static Silent silent;
    c10::WarningUtils::WarningHandlerGuard guard(&silent);
    at::quantize_per_tensor(at::zeros({1}), 1.0, 0, at::kQUInt8);
    return true;
  } catch (const std::exception& e) {
    set_error(err, err_len, e.what());
    return false;
  }
}

// Packs a per-channel qint8 weight [out, in, 3, 3] and its f32 bias for square stride and
// padding. Returns the packed parameters (an IValue the caller frees with
// grasp_packed_conv_free), or null with a message in `err`.
void* grasp_packed_conv_new(const at::Tensor* qweight, const at::Tensor* bias, int64_t stride, int64_t padding,
                            char* err, size_t err_len) {
  try {
    static const c10::OperatorHandle prepack = op("quantized::conv2d_prepack", "");
    torch::jit::Stack stack;
    stack.emplace_back(*qweight);
    stack.emplace_back(*bias);
    stack.emplace_back(std::vector<int64_t>{stride, stride});
    stack.emplace_back(std::vector<int64_t>{padding, padding});
    stack.emplace_back(std::vector<int64_t>{1, 1});
    stack.emplace_back(static_cast<int64_t>(1));
    prepack.callBoxed(&stack);
    return new c10::IValue(std::move(stack.at(0)));
  } catch (const std::exception& e) {
    set_error(err, err_len, e.what());
    return nullptr;
  }
}

void grasp_packed_conv_free(void* packed) { delete static_cast<c10::IValue*>(packed); }

// relu(conv2d(qx)) requantized to quint8 with `scale` and zero point 0 (outputs of a ReLU
// are never negative). Returns a new tensor that the caller owns, or null with a message.
at::Tensor* grasp_quantized_conv2d_relu(const at::Tensor* qx, const void* packed, double scale, char* err,
                                        size_t err_len) {
  try {
    static const c10::OperatorHandle conv = op("quantized::conv2d_relu", "new");
    torch::jit::Stack stack;
    stack.emplace_back(*qx);
    stack.emplace_back(*static_cast<const c10::IValue*>(packed));
    stack.emplace_back(scale);
    stack.emplace_back(static_cast<int64_t>(0));
    conv.callBoxed(&stack);
    return new at::Tensor(stack.at(0).toTensor());
  } catch (const std::exception& e) {
    set_error(err, err_len, e.what());
    return nullptr;
  }
}
}
