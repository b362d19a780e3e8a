// The two ceilings of the CUDA Map stage, measured on the card (METHOD.md: count the floor
// first): device memory bandwidth (a large device-to-device copy, bytes read + written) and
// trilinear texture sampling along coherent rays (a monolithic ray caster over one 3D
// texture: no bricks, no fragments, no early termination), plus pinned host -> 3D array
// upload. Prints one JSON object. Built with VOXSTREAM_CUDA as bin/gpu-ceilings.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include <cuda_runtime.h>

#include "gpu/cuda/check.hpp"
#include "gpu/cuda/texture.hpp"

namespace {

__global__ void fill(float* v, size_t n)
{
    for (size_t i = blockIdx.x * size_t(blockDim.x) + threadIdx.x; i < n; i += size_t(gridDim.x) * blockDim.x) {
        const unsigned h = unsigned(i) * 2654435761u;
        v[i] = float(h >> 8) * (1.0f / 16777216.0f);
    }
}

/// One ray per pixel through an N^3 texture along an oblique direction, step 1 texel,
/// emission-absorption with a linear ramp; out keeps the compiler from dropping the loop.
__global__ void monolithic(cudaTextureObject_t tex, int n, int width, int height, float* out, unsigned long long* samples)
{
    const int x = blockIdx.x * blockDim.x + threadIdx.x, y = blockIdx.y * blockDim.y + threadIdx.y;
    if (x >= width || y >= height) return;
    // Rays parallel to d = normalize(1, 0.6, 0.35) through a plane facing it.
    const float dx = 0.8241f, dy = 0.4945f, dz = 0.2884f;
    const float u = (float(x) + 0.5f) / float(width) - 0.5f, v = (float(y) + 0.5f) / float(height) - 0.5f;
    const float c = 0.5f * float(n);
    // Two axes orthogonal to d.
    const float ax = -dy, ay = dx, az = 0.0f;
    const float bx = dy * az - dz * ay, by = dz * ax - dx * az, bz = dx * ay - dy * ax;
    const float s = 0.9f * float(n);
    float px = c + s * (u * ax + v * bx) - dx * float(n), py = c + s * (u * ay + v * by) - dy * float(n),
          pz = c + s * (u * az + v * bz) - dz * float(n);
    float t = 1.0f, r = 0.0f;
    unsigned long long count = 0;
    for (int i = 0; i < 2 * n; ++i, px += dx, py += dy, pz += dz) {
        if (px < 0 || py < 0 || pz < 0 || px > float(n - 1) || py > float(n - 1) || pz > float(n - 1)) continue;
        const float val = tex3D<float>(tex, px + 0.5f, py + 0.5f, pz + 0.5f);
        const float a = 0.004f * val;
        r += t * a * val;
        t *= 1.0f - a;
        ++count;
    }
    out[y * width + x] = r + t;
    atomicAdd(samples, count);
}

float median(std::vector<float> v)
{
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

} // namespace

int main(int argc, char** argv)
{
    try {
        cudaDeviceProp prop{};
        VX_CUDA_CHECK(cudaGetDeviceProperties(&prop, 0));
        cudaEvent_t e0, e1;
        VX_CUDA_CHECK(cudaEventCreate(&e0));
        VX_CUDA_CHECK(cudaEventCreate(&e1));
        const auto timeIt = [&](auto&& body, int reps) {
            body();
            VX_CUDA_CHECK(cudaDeviceSynchronize());
            std::vector<float> ms;
            for (int i = 0; i < reps; ++i) {
                VX_CUDA_CHECK(cudaEventRecord(e0));
                body();
                VX_CUDA_CHECK(cudaEventRecord(e1));
                VX_CUDA_CHECK(cudaEventSynchronize(e1));
                float m = 0;
                VX_CUDA_CHECK(cudaEventElapsedTime(&m, e0, e1));
                ms.push_back(m);
            }
            return median(ms);
        };
        // Device memory: 2 GiB copy, read + write counted.
        const size_t bytes = size_t(2) << 30;
        float *a = nullptr, *b = nullptr;
        VX_CUDA_CHECK(cudaMalloc(&a, bytes));
        VX_CUDA_CHECK(cudaMalloc(&b, bytes));
        fill<<<1024, 256>>>(a, bytes / 4);
        VX_CUDA_CHECK_LAUNCH("fill");
        const float copyMs = timeIt([&] { VX_CUDA_CHECK(cudaMemcpy(b, a, bytes, cudaMemcpyDeviceToDevice)); }, 10);
        const double hbm = 2.0 * double(bytes) / (copyMs * 1e-3);

        std::printf("{\"device\": \"%s\", \"sms\": %d, \"hbm_copy_gb_per_s\": %.1f", prop.name, prop.multiProcessorCount, hbm * 1e-9);
        // Pinned host -> 3D array (64^3 + 1 bricks, as the atlas receives them) and texture rate.
        for (int n : {512, 1024}) {
            cudaArray_t array = nullptr;
            const cudaChannelFormatDesc f = cudaCreateChannelDesc<float>();
            VX_CUDA_CHECK(cudaMalloc3DArray(&array, &f, make_cudaExtent(size_t(n), size_t(n), size_t(n))));
            // Filled from the 2 GiB random buffer, in slabs that fit it.
            const int slab = int(std::min<size_t>(size_t(n), bytes / (size_t(n) * size_t(n) * 4)));
            for (int z = 0; z < n; z += slab) {
                cudaMemcpy3DParms p{};
                p.srcPtr = make_cudaPitchedPtr(a, size_t(n) * 4, size_t(n), size_t(n));
                p.dstArray = array;
                p.dstPos = make_cudaPos(0, 0, size_t(z));
                p.extent = make_cudaExtent(size_t(n), size_t(n), size_t(std::min(slab, n - z)));
                p.kind = cudaMemcpyDeviceToDevice;
                VX_CUDA_CHECK(cudaMemcpy3D(&p));
            }
            const cudaTextureObject_t tex = vx::gpu::linearTexture(array); // the renderer's own setup
            unsigned long long* samples = nullptr;
            VX_CUDA_CHECK(cudaMalloc(&samples, sizeof *samples));
            for (int w : {512, 2048}) {
                const dim3 block(16, 8), grid(unsigned((w + 15) / 16), unsigned((w + 7) / 8));
                const float ms = timeIt([&] { monolithic<<<grid, block>>>(tex, n, w, w, b, samples); }, 20);
                VX_CUDA_CHECK_LAUNCH("monolithic");
                unsigned long long s0 = 0;
                VX_CUDA_CHECK(cudaMemset(samples, 0, sizeof *samples));
                monolithic<<<grid, block>>>(tex, n, w, w, b, samples);
                VX_CUDA_CHECK_LAUNCH("monolithic");
                VX_CUDA_CHECK(cudaMemcpy(&s0, samples, sizeof s0, cudaMemcpyDeviceToHost));
                std::printf(", \"monolithic_%d_%d_ms\": %.3f, \"monolithic_%d_%d_gsamples_per_s\": %.1f", n, w, ms, n, w,
                            double(s0) / (ms * 1e-3) * 1e-9);
            }
            VX_CUDA_CHECK(cudaDestroyTextureObject(tex));
            VX_CUDA_CHECK(cudaFreeArray(array));
            VX_CUDA_CHECK(cudaFree(samples));
        }
        {
            const int d = 66;
            const size_t bricks = 256, brickFloats = size_t(d) * d * d;
            float* host = nullptr;
            VX_CUDA_CHECK(cudaMallocHost(&host, bricks * brickFloats * 4));
            std::fill(host, host + bricks * brickFloats, 0.5f);
            cudaArray_t array = nullptr;
            const cudaChannelFormatDesc f = cudaCreateChannelDesc<float>();
            VX_CUDA_CHECK(cudaMalloc3DArray(&array, &f, make_cudaExtent(size_t(d) * 16, size_t(d) * 16, size_t(d))));
            const float ms = timeIt(
                [&] {
                    for (size_t i = 0; i < bricks; ++i) {
                        cudaMemcpy3DParms p{};
                        p.srcPtr = make_cudaPitchedPtr(host + i * brickFloats, size_t(d) * 4, size_t(d), size_t(d));
                        p.dstArray = array;
                        p.dstPos = make_cudaPos(size_t(d) * (i % 16), size_t(d) * (i / 16), 0);
                        p.extent = make_cudaExtent(size_t(d), size_t(d), size_t(d));
                        p.kind = cudaMemcpyHostToDevice;
                        VX_CUDA_CHECK(cudaMemcpy3DAsync(&p, 0));
                    }
                },
                5);
            std::printf(", \"pinned_to_array_66cubed_gb_per_s\": %.1f", double(bricks * brickFloats * 4) / (ms * 1e-3) * 1e-9);
            VX_CUDA_CHECK(cudaFreeArray(array));
            VX_CUDA_CHECK(cudaFreeHost(host));
        }
        std::printf("}\n");
        VX_CUDA_CHECK(cudaFree(a));
        VX_CUDA_CHECK(cudaFree(b));
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "gpu-ceilings: %s\n", e.what());
        return 1;
    }
}
