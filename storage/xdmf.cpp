// The brick store's XDMF 3 sidecar (xdmf.hpp).
#include "storage/xdmf.hpp"

#include <charconv>

#include "pipeline/error.hpp"

namespace vx::storage {

namespace {

/// Shortest text that reads back as the same double.
std::string number(double v)
{
    char buf[32];
    const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
    return ec == std::errc() ? std::string(buf, end) : std::to_string(v);
}

std::string xmlEscaped(std::string_view text)
{
    std::string out;
    out.reserve(text.size());
    for (char c : text) {
        switch (c) {
        case '&':
            out += "&amp;";
            break;
        case '<':
            out += "&lt;";
            break;
        case '>':
            out += "&gt;";
            break;
        case '"':
            out += "&quot;";
            break;
        case '\'':
            out += "&apos;";
            break;
        default:
            out += c;
        }
    }
    return out;
}

/// XDMF's NumberType and Precision for a stored dtype.
std::pair<const char*, int> numberType(DType t)
{
    switch (t) {
    case DType::U8:
        return {"UChar", 1};
    case DType::I8:
        return {"Char", 1};
    // (Xdmf3 reads "Int"/"UInt" of any precision as 32 bits; "Short"/"UShort" are 16.)
    case DType::U16:
        return {"UShort", 2};
    case DType::I16:
        return {"Short", 2};
    case DType::U32:
        return {"UInt", 4};
    case DType::I32:
        return {"Int", 4};
    case DType::F32:
        return {"Float", 4};
    case DType::F64:
        return {"Float", 8};
    }
    return {"Float", 4};
}

} // namespace

std::string brickStoreXdmf(std::string_view h5FileName, std::string_view attribute, DType dtype, const LevelGeometry& g,
                           int level)
{
    const auto [type, precision] = numberType(dtype);
    const std::string file = xmlEscaped(h5FileName);
    const std::string name = xmlEscaped(attribute.empty() ? std::string_view("value") : attribute);
    // XDMF orders every triple slowest axis first: z y x, as the HDF5 datasets are stored.
    const std::string dims = std::to_string(g.dims[2]) + " " + std::to_string(g.dims[1]) + " " + std::to_string(g.dims[0]);
    std::string x;
    x += "<?xml version=\"1.0\" ?>\n";
    x += "<!DOCTYPE Xdmf SYSTEM \"Xdmf.dtd\" []>\n";
    x += "<Xdmf Version=\"3.0\" xmlns:xi=\"http://www.w3.org/2001/XInclude\">\n";
    x += "  <Domain>\n";
    x += "    <Grid Name=\"level" + std::to_string(level) + "\" GridType=\"Uniform\">\n";
    x += "      <Topology TopologyType=\"3DCoRectMesh\" Dimensions=\"" + dims + "\"/>\n";
    x += "      <Geometry GeometryType=\"ORIGIN_DXDYDZ\">\n";
    x += "        <DataItem Name=\"Origin\" Dimensions=\"3\" NumberType=\"Float\" Precision=\"8\" Format=\"XML\">" +
         number(g.origin[2]) + " " + number(g.origin[1]) + " " + number(g.origin[0]) + "</DataItem>\n";
    x += "        <DataItem Name=\"Spacing\" Dimensions=\"3\" NumberType=\"Float\" Precision=\"8\" Format=\"XML\">" +
         number(g.spacing[2]) + " " + number(g.spacing[1]) + " " + number(g.spacing[0]) + "</DataItem>\n";
    x += "      </Geometry>\n";
    x += "      <Attribute Name=\"" + name + "\" AttributeType=\"Scalar\" Center=\"Node\">\n";
    x += "        <DataItem Dimensions=\"" + dims + "\" NumberType=\"" + type + "\" Precision=\"" + std::to_string(precision) +
         "\" Format=\"HDF\">" + file + ":/levels/" + std::to_string(level) + "</DataItem>\n";
    x += "      </Attribute>\n";
    x += "    </Grid>\n";
    x += "  </Domain>\n";
    x += "</Xdmf>\n";
    return x;
}

bool isBrickStoreXdmf(std::string_view text, std::string_view h5FileName, int level)
{
    std::string item(1, '>'); // (appended: GCC 12 warns, falsely, of "literal" + std::string&&)
    item += xmlEscaped(h5FileName);
    item += ":/levels/" + std::to_string(level) + "</DataItem>";
    return text.rfind("<?xml", 0) == 0 && text.find("<Xdmf ") != std::string_view::npos && text.find(item) != std::string_view::npos;
}

std::filesystem::path xdmfPathOf(const std::filesystem::path& store, int level)
{
    std::filesystem::path p = store;
    return level == 0 ? p.replace_extension(".xdmf") : p.replace_extension(".lod" + std::to_string(level) + ".xdmf");
}

} // namespace vx::storage
