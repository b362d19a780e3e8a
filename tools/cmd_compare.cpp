// `voxstream compare A.npy B.npy [--diff D.png] [--diff-max E] [--json]`: the error of image A
// against image B (RMSE, PSNR, max and 99th-percentile abs error, per channel and overall) and
// an optional heat map of the per-pixel max channel error.
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "pipeline/atomic_file.hpp"
#include "pipeline/error.hpp"
#include "stages/image_io.hpp"
#include "stages/reference.hpp"
#include "tools/cli.hpp"

namespace vx::cli {

namespace {

struct CompareOptions {
    std::string a, b, diff;
    double diffMax = 0;
    bool json = false;
};

stages::ImageRGBA readImage(const std::string& path)
{
    if (stages::imageFormatFor(path) != stages::ImageFormat::NPY)
        throw InputError(path + ": compare reads float .npy images (render -o FILE.npy)");
    return stages::readNpyImage(path);
}

std::string fmt(double v, const char* f = "%.6g")
{
    char buf[64];
    std::snprintf(buf, sizeof buf, f, v);
    return buf;
}

int runCompare(const CompareOptions& o)
{
    if (!(o.diffMax >= 0) || !std::isfinite(o.diffMax)) throw InputError("--diff-max must be a non-negative number");
    pipeline::checkOutputs({{o.a, ""}, {o.b, ""}}, {o.diff});
    const stages::ImageRGBA a = readImage(o.a);
    const stages::ImageRGBA b = readImage(o.b);
    if (a.width != b.width || a.height != b.height)
        throw InputError("images differ in shape: " + o.a + " is " + std::to_string(a.width) + "x" + std::to_string(a.height) +
                         ", " + o.b + " is " + std::to_string(b.width) + "x" + std::to_string(b.height));
    if (!o.diff.empty() && stages::imageFormatFor(o.diff) != stages::ImageFormat::PNG)
        throw InputError("--diff " + o.diff + ": the heat map is a .png");
    const stages::ImageError e = stages::compareImages(a, b);
    if (!o.diff.empty()) stages::writeImage(o.diff, stages::errorHeatMap(a, b, o.diffMax), std::array<float, 3>{0, 0, 0});

    static const char* names[4] = {"r", "g", "b", "a"};
    if (o.json) {
        nlohmann::json j;
        j["a"] = o.a;
        j["b"] = o.b;
        j["width"] = e.width;
        j["height"] = e.height;
        j["rmse"] = e.rmse;
        j["psnr_db"] = std::isinf(e.psnr) ? nlohmann::json(nullptr) : nlohmann::json(e.psnr); // null: identical
        j["max_abs"] = e.maxAbs;
        j["p99_abs"] = e.p99;
        j["rmse_255"] = e.rmse * 255;
        j["max_abs_255"] = e.maxAbs * 255;
        j["p99_abs_255"] = e.p99 * 255;
        j["non_finite"] = e.nonFinite;
        for (std::size_t c = 0; c < 4; ++c) {
            nlohmann::json ch;
            ch["rmse"] = e.rmseChannel[c];
            ch["max_abs"] = e.maxAbsChannel[c];
            ch["p99_abs"] = e.p99Channel[c];
            ch["max_abs_255"] = e.maxAbsChannel[c] * 255;
            ch["p99_abs_255"] = e.p99Channel[c] * 255;
            j["channels"][names[c]] = ch;
        }
        if (!o.diff.empty()) j["diff"] = o.diff;
        std::cout << j.dump(2) << "\n";
        return 0;
    }
    std::cout << "images:    " << e.width << "x" << e.height << " (" << o.a << " vs " << o.b << ")\n";
    std::cout << "rmse:      " << fmt(e.rmse) << " (" << fmt(e.rmse * 255, "%.4f") << "/255)\n";
    std::cout << "psnr:      " << (std::isinf(e.psnr) ? std::string("inf") : fmt(e.psnr, "%.2f")) << " dB (peak 1)\n";
    std::cout << "max abs:   " << fmt(e.maxAbs) << " (" << fmt(e.maxAbs * 255, "%.4f") << "/255)\n";
    std::cout << "p99 abs:   " << fmt(e.p99) << " (" << fmt(e.p99 * 255, "%.4f") << "/255; per pixel, max over channels)\n";
    for (std::size_t c = 0; c < 4; ++c)
        std::cout << "channel " << names[c] << ": rmse " << fmt(e.rmseChannel[c]) << ", max abs " << fmt(e.maxAbsChannel[c])
                  << " (" << fmt(e.maxAbsChannel[c] * 255, "%.4f") << "/255), p99 abs " << fmt(e.p99Channel[c]) << " ("
                  << fmt(e.p99Channel[c] * 255, "%.4f") << "/255)\n";
    if (e.nonFinite) std::cout << "non-finite: " << e.nonFinite << " values (counted as error 1)\n";
    if (!o.diff.empty()) std::cout << "diff:      " << o.diff << "\n";
    return 0;
}

} // namespace

Runner addCompare(CLI::App& app)
{
    auto o = std::make_shared<CompareOptions>();
    CLI::App* sub = app.get_name() == "compare"
                        ? &app
                        : app.add_subcommand("compare", "Error of image A against image B (float .npy): RMSE, PSNR, max and p99 abs error, heat map");
    sub->add_option("a", o->a, "image under test (.npy, as render -o writes)")->required();
    sub->add_option("b", o->b, "reference image (.npy), same shape")->required();
    sub->add_option("--diff", o->diff, "write a heat map PNG of the per-pixel max abs channel error");
    sub->add_option("--diff-max", o->diffMax, "--diff: error shown white (default: the largest error)");
    sub->add_flag("--json", o->json, "print one JSON object instead of lines");
    return [o] { return runCompare(*o); };
}

} // namespace vx::cli
