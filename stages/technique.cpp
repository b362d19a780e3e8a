#include "stages/technique.hpp"

#include <string>
#include <type_traits>

#include "pipeline/error.hpp"

namespace vx::stages {

std::vector<Technique> allTechniques()
{
    constexpr std::size_t n = std::variant_size_v<Technique>;
    std::vector<Technique> out;
    out.reserve(n);
    [&]<std::size_t... I>(std::index_sequence<I...>) {
        ((isMode<std::variant_alternative_t<I, Technique>>() ? void(out.emplace_back(std::in_place_index<I>)) : void()), ...);
    }(std::make_index_sequence<n>());
    return out;
}

Technique techniqueNamed(const std::string& name)
{
    for (const Technique& t : allTechniques())
        if (name == techniqueName(t)) return t;
    throw InputError("--mode must be one of " + techniqueNames() + ", got '" + name + "'");
}

const char* techniqueName(const Technique& technique)
{
    return std::visit([](const auto& t) { return std::decay_t<decltype(t)>::kName; }, technique);
}

std::string techniqueOption(const Technique& technique)
{
    return std::visit(
        [](const auto& tech) -> std::string {
            using Tech = std::decay_t<decltype(tech)>;
            if constexpr (isMode<Tech>()) return std::string("--mode ") + Tech::kName;
            else return Tech::kOption;
        },
        technique);
}

std::string techniqueNames()
{
    std::string out;
    for (const Technique& t : allTechniques()) out += (out.empty() ? "" : ", ") + std::string(techniqueName(t));
    return out;
}

Technique litTechnique(const Technique& technique, const hd::Lighting& lighting)
{
    return std::visit(
        [&](const auto& tech) -> Technique {
            using Tech = std::decay_t<decltype(tech)>;
            if constexpr (std::is_same_v<Tech, hd::Dvr>) {
                hd::ShadedDvr lit;
                static_cast<hd::Dvr&>(lit) = tech;
                lit.lighting = lighting;
                return lit;
            } else if constexpr (requires(Tech t) { t.lighting = lighting; }) {
                Tech lit = tech;
                lit.lighting = lighting;
                return lit;
            } else {
                throw InputError(std::string("--shade and the lighting options apply to --mode dvr and iso, not ") + Tech::kName);
            }
        },
        technique);
}

void validateTechnique(const Technique& technique)
{
    std::visit(
        [](const auto& tech) {
            if constexpr (requires { tech.invalid(); }) {
                if (const char* why = tech.invalid()) throw InputError(why);
            }
        },
        technique);
}

TechniqueTraits traitsOf(const Technique& technique)
{
    return std::visit([](const auto& t) { return traitsOf<std::decay_t<decltype(t)>>(); }, technique);
}

} // namespace vx::stages
