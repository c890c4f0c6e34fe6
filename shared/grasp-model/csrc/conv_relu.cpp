// Convolution with its ReLU fused, through oneDNN's post-op (the dispatcher's
// mkldnn::_convolution_pointwise, which tch does not wrap). In eager libtorch a conv2d
// followed by relu_ runs the ReLU as a separate pass over the activations, and in bf16 that
// pass has only an AVX2 kernel: measured, it was 17% of in-process detection time on an AMX
// Xeon. The fused op gives the same values (tested against conv2d + relu in f32 and bf16).
#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/core/stack.h>

#include <exception>
#include <string>

#include "shim_error.h"

namespace {

using grasp_shim::set_error;

const c10::OperatorHandle& conv_pointwise() {
  static const c10::OperatorHandle op =
      c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_convolution_pointwise", "");
  return op;
}

}  // namespace

extern "C" {

// relu(conv2d(x, w, b)) with square stride and padding, dilation 1, one group. Returns a new
// tensor that the caller owns (tch frees it as any of its tensors), or null with a message in
// `err` (the op missing from this libtorch, or a shape error).
at::Tensor* grasp_conv2d_relu(const at::Tensor* x, const at::Tensor* w, const at::Tensor* b, int64_t stride,
                              int64_t padding, char* err, size_t err_len) {
  try {
    torch::jit::Stack stack;
    stack.reserve(10);
    stack.emplace_back(*x);
    stack.emplace_back(*w);
    stack.emplace_back(*b);
    stack.emplace_back(std::vector<int64_t>{padding, padding});
    stack.emplace_back(std::vector<int64_t>{stride, stride});
    stack.emplace_back(std::vector<int64_t>{1, 1});
    stack.emplace_back(static_cast<int64_t>(1));
    stack.emplace_back(std::string("relu"));
    stack.emplace_back(c10::List<std::optional<at::Scalar>>());
    stack.emplace_back(c10::IValue());
    conv_pointwise().callBoxed(&stack);
    return new at::Tensor(stack.at(0).toTensor());
  } catch (const std::exception& e) {
    set_error(err, err_len, e.what());
    return nullptr;
  }
}
}
