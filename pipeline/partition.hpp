/// @file pipeline/partition.hpp
/// @brief Which rank reduces which key, and where a key lives in that rank's result array.
///        Host compilers only.
///
/// Keys are dense: 0 <= key < width * height, a pixel index y * width + x for rendering
/// (any dense key space with width = numKeys, height = 1 otherwise).
#pragma once

#include <cstdint>
#include <vector>

#include "pipeline/error.hpp"

namespace vx::pipeline {

using Key = std::uint32_t;

class KeyPartition {
public:
    enum class Kind {
        RoundRobin, ///< key % ranks: the seed paper's per-pixel interleave, best load balance
        Tiles,      ///< square tiles of tileSize^2 keys dealt round-robin: compact pixel sets
    };

    /// @throw vx::Error for ranks < 1 or an empty key space.
    KeyPartition(std::uint32_t width, std::uint32_t height, int ranks, Kind kind = Kind::RoundRobin,
                 std::uint32_t tileSize = 64);

    int ranks() const noexcept { return m_ranks; }
    std::uint64_t numKeys() const noexcept { return std::uint64_t(m_width) * m_height; }
    std::uint32_t width() const noexcept { return m_width; }
    std::uint32_t height() const noexcept { return m_height; }
    Kind kind() const noexcept { return m_kind; }

    int owner(Key key) const noexcept
    {
        if (m_kind == Kind::RoundRobin) return int(key % std::uint32_t(m_ranks));
        return int(tileOf(key) % std::uint32_t(m_ranks));
    }
    /// Position of key in its owner's result array.
    std::uint32_t localIndex(Key key) const noexcept
    {
        if (m_kind == Kind::RoundRobin) return key / std::uint32_t(m_ranks);
        return m_localIndex[key];
    }
    std::uint32_t ownedCount(int rank) const noexcept { return m_owned[std::size_t(rank)]; }
    /// The key at position local of rank's result array (inverse of localIndex).
    Key keyAt(int rank, std::uint32_t local) const noexcept
    {
        if (m_kind == Kind::RoundRobin) return local * std::uint32_t(m_ranks) + std::uint32_t(rank);
        return m_keys[std::size_t(rank)][local];
    }

private:
    std::uint32_t tileOf(Key key) const noexcept
    {
        const std::uint32_t x = key % m_width, y = key / m_width;
        return (y / m_tile) * m_tilesX + x / m_tile;
    }

    std::uint32_t m_width, m_height;
    int m_ranks;
    Kind m_kind;
    std::uint32_t m_tile = 64, m_tilesX = 1;
    std::vector<std::uint32_t> m_owned;
    std::vector<std::uint32_t> m_localIndex;      // tiles only
    std::vector<std::vector<Key>> m_keys;         // tiles only
};

inline KeyPartition::KeyPartition(std::uint32_t width, std::uint32_t height, int ranks, Kind kind,
                                  std::uint32_t tileSize)
    : m_width(width), m_height(height), m_ranks(ranks), m_kind(kind), m_tile(tileSize)
{
    if (ranks < 1) throw Error("key partition: need at least one rank");
    if (width == 0 || height == 0) throw Error("key partition: empty key space");
    if (std::uint64_t(width) * height > 0xffffffffull) throw Error("key partition: more than 2^32 keys");
    if (m_tile == 0) throw Error("key partition: tile size 0");
    m_owned.assign(std::size_t(ranks), 0);
    if (kind == Kind::RoundRobin) {
        const std::uint64_t n = numKeys();
        for (int r = 0; r < ranks; ++r)
            m_owned[std::size_t(r)] = std::uint32_t(n / std::uint64_t(ranks) + (std::uint64_t(r) < n % std::uint64_t(ranks) ? 1 : 0));
        return;
    }
    m_tilesX = (width + m_tile - 1) / m_tile;
    m_localIndex.resize(std::size_t(numKeys()));
    m_keys.resize(std::size_t(ranks));
    for (Key k = 0; k < Key(numKeys()); ++k) {
        const int r = owner(k);
        m_localIndex[k] = m_owned[std::size_t(r)]++;
        m_keys[std::size_t(r)].push_back(k);
    }
}

} // namespace vx::pipeline
