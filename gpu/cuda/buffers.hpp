/// @file gpu/cuda/buffers.hpp
/// @brief Move-only owners of pinned host and device memory, the buffer kind as a type
///        (STYLE.md habit 6): a copy between kinds names both, mixing them fails to compile.
///        nvcc and host compilers that see cuda_runtime.h.
///
/// cudaMallocHost and cudaMalloc synchronize the device, so these are made once (pools,
/// per-slot resources) and grown rarely, never per brick.
#pragma once

#include <cstddef>
#include <utility>

#include <cuda_runtime.h>

#include "gpu/cuda/check.hpp"

namespace vx::gpu {

struct PinnedKind {
    static void* allocate(std::size_t bytes)
    {
        void* p = nullptr;
        VX_CUDA_CHECK(cudaMallocHost(&p, bytes));
        return p;
    }
    static void release(void* p) noexcept { VX_CUDA_WARN(cudaFreeHost(p)); }
};

struct DeviceKind {
    static void* allocate(std::size_t bytes)
    {
        void* p = nullptr;
        VX_CUDA_CHECK(cudaMalloc(&p, bytes));
        return p;
    }
    static void release(void* p) noexcept { VX_CUDA_WARN(cudaFree(p)); }
};

template <class T, class Kind>
class Buffer {
public:
    Buffer() = default;
    explicit Buffer(std::size_t count) { reset(count); }
    ~Buffer() { free(); }
    Buffer(const Buffer&) = delete;
    Buffer& operator=(const Buffer&) = delete;
    Buffer(Buffer&& o) noexcept : m_data(std::exchange(o.m_data, nullptr)), m_count(std::exchange(o.m_count, 0)) {}
    Buffer& operator=(Buffer&& o) noexcept
    {
        if (this != &o) {
            free();
            m_data = std::exchange(o.m_data, nullptr);
            m_count = std::exchange(o.m_count, 0);
        }
        return *this;
    }
    /// Drops the contents and holds exactly `count` elements.
    void reset(std::size_t count)
    {
        free();
        if (count) m_data = static_cast<T*>(Kind::allocate(count * sizeof(T)));
        m_count = count;
    }
    /// At least `count` elements (contents lost when it grows by 1.5x or more).
    void reserve(std::size_t count)
    {
        if (count > m_count) reset(count + count / 2);
    }
    T* data() const noexcept { return m_data; }
    std::size_t size() const noexcept { return m_count; }
    std::size_t bytes() const noexcept { return m_count * sizeof(T); }

private:
    void free() noexcept
    {
        if (m_data) Kind::release(m_data);
        m_data = nullptr;
        m_count = 0;
    }
    T* m_data = nullptr;
    std::size_t m_count = 0;
};

template <class T> using PinnedBuffer = Buffer<T, PinnedKind>;
template <class T> using DeviceBuffer = Buffer<T, DeviceKind>;

/// Host -> device, asynchronous on `stream` (pinned source: truly asynchronous).
template <class T>
void copyAsync(const DeviceBuffer<T>& dst, const PinnedBuffer<T>& src, std::size_t count, cudaStream_t stream,
               std::size_t dstOffset = 0, std::size_t srcOffset = 0)
{
    VX_CHECK(dstOffset + count <= dst.size() && srcOffset + count <= src.size());
    VX_CUDA_CHECK(cudaMemcpyAsync(dst.data() + dstOffset, src.data() + srcOffset, count * sizeof(T), cudaMemcpyHostToDevice, stream));
}
/// Device -> host, asynchronous on `stream`.
template <class T>
void copyAsync(const PinnedBuffer<T>& dst, const DeviceBuffer<T>& src, std::size_t count, cudaStream_t stream,
               std::size_t dstOffset = 0, std::size_t srcOffset = 0)
{
    VX_CHECK(dstOffset + count <= dst.size() && srcOffset + count <= src.size());
    VX_CUDA_CHECK(cudaMemcpyAsync(dst.data() + dstOffset, src.data() + srcOffset, count * sizeof(T), cudaMemcpyDeviceToHost, stream));
}

} // namespace vx::gpu
