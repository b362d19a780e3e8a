/// @file stages/camera_file.cpp
/// @brief ParaView .pvcc camera files through expat. Host compilers only.
#include "stages/camera_file.hpp"

#include <expat.h>

#include <charconv>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <vector>

#include "pipeline/error.hpp"
#include "storage/posix_file.hpp"

namespace vx::stages {
namespace {

/// ParaView writes a few KiB; anything past this is not a camera file.
constexpr std::size_t kMaxCameraFileBytes = 1u << 20;

struct Property {
    std::size_t count = 0;           ///< number_of_elements
    std::map<long, double> elements; ///< index -> value
};

struct ParseState {
    XML_Parser parser = nullptr;
    std::vector<std::string> open;              ///< element names from the root down
    std::map<std::string, Property> properties; ///< the camera's, by name
    std::string current;                        ///< the Property being read ("": none of ours)
    std::string error;

    void fail(std::string why)
    {
        if (error.empty()) error = "line " + std::to_string(XML_GetCurrentLineNumber(parser)) + ": " + std::move(why);
        XML_StopParser(parser, XML_FALSE);
    }
};

/// The number of elements of each camera property the file is read for (0: not one of them).
std::size_t cameraPropertySize(std::string_view name)
{
    for (const auto& [n, size] : {std::pair{"CameraPosition", 3}, {"CameraFocalPoint", 3}, {"CameraViewUp", 3}, {"CameraViewAngle", 1},
                                  {"CameraParallelScale", 1}, {"CameraParallelProjection", 1}})
        if (name == n) return std::size_t(size);
    return 0;
}

const char* attribute(const XML_Char** attributes, const char* name)
{
    for (const XML_Char** a = attributes; *a; a += 2)
        if (std::strcmp(a[0], name) == 0) return a[1];
    return nullptr;
}

template <class T> bool parseWhole(const char* text, T& out)
{
    const char* end = text + std::strlen(text);
    const auto [last, ec] = std::from_chars(text, end, out);
    return text != end && ec == std::errc() && last == end;
}

void XMLCALL startElement(void* user, const XML_Char* name, const XML_Char** attributes)
{
    auto& s = *static_cast<ParseState*>(user);
    if (s.open.empty() && std::strcmp(name, "PVCameraConfiguration") != 0) {
        s.fail(std::string("the root element is <") + name + ">, not <PVCameraConfiguration> (a ParaView camera file)");
        return;
    }
    const std::string parent = s.open.empty() ? "" : s.open.back();
    s.open.emplace_back(name);
    if (std::strcmp(name, "Property") == 0) {
        const char* property = attribute(attributes, "name");
        s.current.clear();
        const std::size_t want = property ? cameraPropertySize(property) : 0;
        if (want == 0) return;
        if (s.properties.count(property)) return s.fail(std::string(property) + " is given twice");
        const char* count = attribute(attributes, "number_of_elements");
        std::size_t n = 0;
        if (!count || !parseWhole(count, n) || n != want)
            return s.fail(std::string(property) + " must have number_of_elements=\"" + std::to_string(want) + "\"");
        s.current = property;
        s.properties[s.current].count = n;
    } else if (std::strcmp(name, "Element") == 0 && parent == "Property" && !s.current.empty()) {
        Property& p = s.properties[s.current];
        const char* index = attribute(attributes, "index");
        const char* value = attribute(attributes, "value");
        long i = -1;
        double v = 0;
        if (!index || !parseWhole(index, i) || i < 0 || std::size_t(i) >= p.count)
            return s.fail(s.current + ": an Element's index must be 0.." + std::to_string(p.count - 1));
        if (!value || !parseWhole(value, v) || !std::isfinite(v))
            return s.fail(s.current + "[" + std::to_string(i) + "]: value \"" + (value ? printableText(value) : "") +
                          "\" is not a finite number");
        if (!p.elements.emplace(i, v).second) return s.fail(s.current + "[" + std::to_string(i) + "] is given twice");
    }
}

void XMLCALL endElement(void* user, const XML_Char* name)
{
    auto& s = *static_cast<ParseState*>(user);
    if (std::strcmp(name, "Property") == 0) s.current.clear();
    if (!s.open.empty()) s.open.pop_back();
}

/// No document type: a camera file has none, and refusing it keeps entity expansion out.
void XMLCALL startDoctype(void* user, const XML_Char*, const XML_Char*, const XML_Char*, int)
{
    static_cast<ParseState*>(user)->fail("a DOCTYPE declaration, which a ParaView camera file does not have");
}

} // namespace

SavedCamera parseCameraFile(std::string_view xml, const std::string& label)
{
    const auto fail = [&](const std::string& why) -> void { throw InputError(label + ": " + why); };
    if (xml.size() > kMaxCameraFileBytes) fail("larger than 1 MiB, not a ParaView camera file (.pvcc)");
    std::unique_ptr<std::remove_pointer_t<XML_Parser>, decltype(&XML_ParserFree)> parser(XML_ParserCreate(nullptr), &XML_ParserFree);
    if (!parser) throw Error(label + ": cannot make an XML parser (out of memory)");
    ParseState state;
    state.parser = parser.get();
    XML_SetUserData(parser.get(), &state);
    XML_SetElementHandler(parser.get(), startElement, endElement);
    XML_SetStartDoctypeDeclHandler(parser.get(), startDoctype);
    if (XML_Parse(parser.get(), xml.data(), int(xml.size()), XML_TRUE) != XML_STATUS_OK) {
        if (!state.error.empty()) fail("not a ParaView camera file: " + state.error);
        fail("not a ParaView camera file: XML error at line " + std::to_string(XML_GetCurrentLineNumber(parser.get())) + ": " +
             XML_ErrorString(XML_GetErrorCode(parser.get())));
    }
    const auto values = [&](const char* name, bool required) -> std::vector<double> {
        const auto it = state.properties.find(name);
        if (it == state.properties.end()) {
            if (required) fail(std::string("no ") + name + " property (a ParaView camera file names CameraPosition, CameraFocalPoint and CameraViewUp)");
            return {};
        }
        std::vector<double> v;
        for (std::size_t i = 0; i < it->second.count; ++i) {
            const auto e = it->second.elements.find(long(i));
            if (e == it->second.elements.end()) fail(std::string(name) + "[" + std::to_string(i) + "] is missing");
            v.push_back(e->second);
        }
        return v;
    };
    SavedCamera c;
    c.source = label;
    const std::vector<double> position = values("CameraPosition", true), focal = values("CameraFocalPoint", true),
                              up = values("CameraViewUp", true), angle = values("CameraViewAngle", false),
                              scale = values("CameraParallelScale", false), parallel = values("CameraParallelProjection", false);
    c.position = {position[0], position[1], position[2]};
    c.focalPoint = {focal[0], focal[1], focal[2]};
    c.viewUp = {up[0], up[1], up[2]};
    if (!angle.empty()) {
        if (!(angle[0] > 0 && angle[0] < 180)) fail("CameraViewAngle must be in (0, 180) degrees");
        c.viewAngle = angle[0];
    }
    if (!scale.empty()) {
        if (!(scale[0] > 0)) fail("CameraParallelScale must be a positive number");
        c.parallelScale = scale[0];
    }
    if (!parallel.empty()) {
        if (parallel[0] != 0 && parallel[0] != 1) fail("CameraParallelProjection must be 0 or 1");
        c.parallel = parallel[0] == 1;
    }
    return c;
}

SavedCamera readCameraFile(const std::string& path)
{
    return parseCameraFile(storage::posix::readSmallFile(path, kMaxCameraFileBytes, "larger than 1 MiB, not a ParaView camera file (.pvcc)"),
                           path);
}

} // namespace vx::stages
