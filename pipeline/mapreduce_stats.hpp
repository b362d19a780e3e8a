/// @file pipeline/mapreduce_stats.hpp
/// @brief What one MapReduce run did, per rank. Host compilers only.
#pragma once

#include <cstddef>

namespace vx::pipeline {

struct MapReduceStats {
    std::size_t items = 0;          ///< items mapped on this rank
    std::size_t valuesEmitted = 0;  ///< by this rank's mappers
    std::size_t valuesKept = 0;     ///< emitted here and reduced here
    std::size_t valuesSent = 0;     ///< emitted here, reduced elsewhere
    std::size_t valuesReceived = 0; ///< emitted elsewhere, reduced here
    std::size_t bytesSent = 0;
    std::size_t bytesReceived = 0;
    std::size_t batchesSent = 0;
    std::size_t peakSlots = 0;      ///< most slots out at once (<= config.slots)
    double mapPhaseMs = 0;          ///< graph: load + map + partition, until drained
    double exchangeMs = 0;          ///< waiting for the other ranks' batches after draining
    double sortMs = 0;
    double reduceMs = 0;
};

} // namespace vx::pipeline
