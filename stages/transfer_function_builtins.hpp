/// @file stages/transfer_function_builtins.hpp
/// @brief The built-in transfer functions, for stages/transfer_function.cpp. Host compilers only.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "stages/transfer_function.hpp"

namespace vx::stages::detail {

const std::vector<std::string>& builtinNames();
/// "grayscale, viridis, ...": for messages.
std::string joinedBuiltinNames();
/// The built-in named `name`, or nullopt.
std::optional<TransferFunction> makeBuiltin(std::string_view name);
/// Opacity rising linearly from 0 to 1 (the built-ins' and colour-only presets').
std::vector<OpacityPoint> linearRamp();

} // namespace vx::stages::detail
