#include "pipeline/transport.hpp"

#include "pipeline/error.hpp"

namespace vx::pipeline {

void LocalTransport::send(int destRank, std::span<const std::byte> batch)
{
    VX_CHECK(destRank == 0);
    VX_CHECK(m_receiver != nullptr);
    countSent(batch.size());
    m_receiver(0, batch); // the receiver (MapReduce ingest) is thread-safe
}

} // namespace vx::pipeline
