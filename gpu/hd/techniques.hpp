/// @file gpu/hd/techniques.hpp
/// @brief The closed set of rendering techniques: the one place a technique is registered.
///        The renderer's variant (stages/technique.hpp), the CUDA kernels and their dispatch
///        (gpu/cuda/caster.cu) and --mode all derive from this list. g++ and nvcc.
///
/// A new technique is its own header (see gpu/hd/technique.hpp for what it provides), its
/// include here and its entry in the list.
#pragma once

#include "gpu/hd/average.hpp"
#include "gpu/hd/dvr.hpp"
#include "gpu/hd/iso.hpp"
#include "gpu/hd/mip.hpp"
#include "gpu/hd/shaded_dvr.hpp"

namespace vx::hd {

using Techniques = TechniqueList<Dvr, Mip, Average, Iso, ShadedDvr>;

} // namespace vx::hd
