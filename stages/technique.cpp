#include "stages/technique.hpp"

#include "pipeline/error.hpp"

namespace vx::stages {

std::vector<Technique> allTechniques()
{
    return [&]<std::size_t... I>(std::index_sequence<I...>) {
        return std::vector<Technique>{Technique(std::in_place_index<I>)...};
    }(std::make_index_sequence<std::variant_size_v<Technique>>());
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

std::string techniqueNames()
{
    std::string out;
    for (const Technique& t : allTechniques()) out += (out.empty() ? "" : ", ") + std::string(techniqueName(t));
    return out;
}

TechniqueTraits traitsOf(const Technique& technique)
{
    return std::visit([](const auto& t) { return traitsOf<std::decay_t<decltype(t)>>(); }, technique);
}

} // namespace vx::stages
