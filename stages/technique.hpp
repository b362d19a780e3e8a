/// @file stages/technique.hpp
/// @brief The renderer's techniques as a closed set (a std::variant over hd::Techniques), their
///        names, and the parts of the MapReduce both backends build from a technique: the
///        reducer, the stitch and the "nothing to cast" test. Host compilers only.
#pragma once

#include <cstddef>
#include <span>
#include <string>
#include <variant>
#include <vector>

#include "gpu/hd/techniques.hpp"
#include "pipeline/partition.hpp"
#include "stages/brick_ranges.hpp"
#include "stages/frame_context.hpp"

namespace vx::stages {

namespace detail {
template <class List>
struct VariantOf;
template <class... T>
struct VariantOf<hd::TechniqueList<T...>> {
    using type = std::variant<T...>;
};
} // namespace detail

/// One of hd::Techniques, with its parameters. The index is the technique's place in the list
/// (what the CUDA caster dispatches on).
using Technique = typename detail::VariantOf<hd::Techniques>::type;

/// The technique named `name` (--mode). @throw vx::InputError naming the known ones.
Technique techniqueNamed(const std::string& name);
const char* techniqueName(const Technique& technique);
/// "dvr, mip, average": the names in list order.
std::string techniqueNames();
/// Every technique that is a --mode, with default parameters, in list order (--help, tests).
std::vector<Technique> allTechniques();

/// What code that is not written per technique needs to know of one.
struct TechniqueTraits {
    bool terminates = false;    ///< hd technique kTerminates: early termination, occlusion culling
    bool opacitySkips = false;  ///< kOpacitySkips: bricks and macrocells the TF leaves transparent are skipped
    bool preintegrates = false; ///< kPreintegrates: --preintegrate applies
    std::size_t fragmentBytes = 0;
};
template <class Tech>
constexpr TechniqueTraits traitsOf()
{
    return {Tech::kTerminates, Tech::kOpacitySkips, Tech::kPreintegrates, sizeof(typename Tech::Fragment)};
}
TechniqueTraits traitsOf(const Technique& technique);
/// The names of the techniques whose traits satisfy `has`, "dvr, ..." (messages).
template <class Has>
std::string techniqueNamesWhere(Has has)
{
    std::string out;
    for (const Technique& t : allTechniques())
        if (has(traitsOf(t))) out += (out.empty() ? "" : ", ") + std::string(techniqueName(t));
    return out;
}

/// Whether values in [lo, hi] can show under the technique: its own test (Iso: a value of
/// some opacity in the range) or, by default, some opacity for techniques whose transparent
/// samples add nothing, else always. anyOpacity(lo, hi): the transfer function's test.
template <class Tech, class AnyOpacity>
bool techniqueShows(const Tech& tech, float lo, float hi, const AnyOpacity& anyOpacity)
{
    if constexpr (requires { tech.shows(lo, hi, anyOpacity); }) return tech.shows(lo, hi, anyOpacity);
    else if constexpr (Tech::kOpacitySkips) return anyOpacity(lo, hi);
    else return true;
}

/// Nothing of a brick whose finite values span [lo, hi] (anyFinite: it has some) can show:
/// no finite voxel, or (with ctx.skipEmpty) none that shows under the technique.
template <class Tech>
bool castsNothing(const Tech& tech, const FrameContext& ctx, bool anyFinite, float lo, float hi)
{
    return !anyFinite ||
           (ctx.skipEmpty && !techniqueShows(tech, lo, hi, [&](float a, float b) { return ctx.anyOpacity(a, b); }));
}
inline bool castsNothing(const Technique& technique, const FrameContext& ctx, bool anyFinite, float lo, float hi)
{
    return std::visit([&](const auto& tech) { return castsNothing(tech, ctx, anyFinite, lo, hi); }, technique);
}

/// Voxels every brick needs around its owned box: the technique's (its samples or gradient
/// probes reaching outside the box), by default none.
inline int apronVoxels(const Technique& technique, double step)
{
    return std::visit(
        [&](const auto& tech) {
            if constexpr (requires { tech.apronVoxels(step); }) return tech.apronVoxels(step);
            else return 0;
        },
        technique);
}

/// The technique lit with `lighting` (--shade): DVR becomes ShadedDvr; a technique that lights
/// itself (Iso) takes the coefficients. @throw vx::InputError for a technique that cannot be lit.
Technique litTechnique(const Technique& technique, const hd::Lighting& lighting);

/// @throw vx::InputError when the technique's parameters are not valid (its invalid()).
void validateTechnique(const Technique& technique);

/// Scales the technique's parameters in data units (iso values) with the renderer's samples.
inline void scaleTechniqueValues(Technique& technique, float scale)
{
    std::visit(
        [&](auto& tech) {
            if constexpr (requires { tech.scaleValues(scale); }) tech.scaleValues(scale);
        },
        technique);
}

/// The sample step (units of the smallest spacing) the technique is rendered at unless told
/// otherwise: its kDefaultStep, else 0.5.
inline double defaultStep(const Technique& technique)
{
    return std::visit(
        [](const auto& tech) {
            if constexpr (requires { std::decay_t<decltype(tech)>::kDefaultStep; }) return double(std::decay_t<decltype(tech)>::kDefaultStep);
            else return 0.5;
        },
        technique);
}

/// Whether the technique is a --mode of its own (ShadedDvr is reached through --shade).
template <class Tech>
constexpr bool isMode()
{
    return !requires { Tech::kOption; };
}

/// How a user selects the technique: "--mode NAME", or its own option ("--shade").
std::string techniqueOption(const Technique& technique);

/// The technique's reduce as a pipeline::MapReduce Reducer.
template <class Tech>
struct TechniqueReducer {
    using Fragment = typename Tech::Fragment;
    using Result = typename Tech::template Pixel<float>;
    static constexpr bool kOrdered = Tech::kOrdered;

    Tech tech;
    bool before(const Fragment& x, const Fragment& y) const noexcept
        requires Tech::kOrdered
    {
        return Tech::before(x, y);
    }
    Result identity() const noexcept { return Result{}; }
    void reduce(pipeline::Key, std::span<Fragment> fs, Result& out) const noexcept { out = tech.reduce(fs.data(), unsigned(fs.size())); }
};

/// Writes reduced pixels into a frame's premultiplied RGBA (4 floats a pixel, every pixel
/// written: identity results stitch to their own color).
template <class Tech>
struct TechniqueStitch {
    Tech tech;
    hd::TfTable tf;
    float* pixels;
    void operator()(pipeline::Key key, const typename Tech::template Pixel<float>& p) const
    {
        tech.stitch(p, tf, pixels + std::size_t(key) * 4);
    }
};

} // namespace vx::stages
