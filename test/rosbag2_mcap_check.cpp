// Read an MCAP file the way ROS 2 Jazzy's rosbag2 MCAP storage plugin does, with the same libmcap
// (1.3.0), and report what `ros2 bag info` / `ros2 bag play` would get; exit 1 on what breaks them.
// Mirrors ros2/rosbag2@jazzy rosbag2_storage_mcap/src/mcap_storage.cpp: ensure_summary_read
// (AllowFallbackScan), read_metadata (rosbag2 record, Statistics, a schema per channel,
// offered_qos_profiles / topic_type_hash), message_indexes_present, reset_iterator (log-time order).
// Build: g++ -std=c++17 -I third_party/libmcap-1.3.0/include rosbag2_mcap_check.cpp -lzstd -llz4
#define MCAP_IMPLEMENTATION
#include <mcap/reader.hpp>

#include <fstream>
#include <iostream>
#include <map>
#include <set>
#include <string>

static int fail(const std::string& what) {
  std::cout << "FAIL " << what << std::endl;
  return 1;
}

int main(int argc, char** argv) {
  if (argc != 2) return fail("usage: rosbag2_mcap_check FILE.mcap");
  std::ifstream input(argv[1], std::ios::binary);
  if (!input.is_open()) return fail("cannot open file");
  mcap::FileStreamReader source(input);
  mcap::McapReader reader;
  auto status = reader.open(source);
  if (!status.ok()) return fail("open: " + status.message);
  status = reader.readSummary(mcap::ReadSummaryMethod::AllowFallbackScan);
  if (!status.ok()) return fail("readSummary: " + status.message);

  const auto& header = reader.header();
  std::cout << "profile " << (header ? header->profile : std::string("?")) << std::endl;

  auto range = reader.metadataIndexes().equal_range("rosbag2");
  for (auto it = range.first; it != range.second; ++it) {
    mcap::Record record{};
    mcap::Metadata metadata{};
    if (!mcap::McapReader::ReadRecord(source, it->second.offset, &record).ok() ||
        !mcap::McapReader::ParseMetadata(record, &metadata).ok()) {
      return fail("rosbag2 metadata record unreadable");
    }
    if (metadata.metadata.count("serialized_metadata") == 0) return fail("no serialized_metadata");
    std::cout << "rosbag2_metadata_bytes " << metadata.metadata.at("serialized_metadata").size() << std::endl;
  }

  const auto stats = reader.statistics();
  if (!stats) return fail("no Statistics record (rosbag2 calls statistics().value())");
  std::cout << "statistics_messages " << stats->messageCount << std::endl;
  std::cout << "duration_ns " << (stats->messageEndTime - stats->messageStartTime) << std::endl;

  std::set<std::string> formats;
  for (const auto& [id, channel] : reader.channels()) {
    const auto schema = reader.schema(channel->schemaId);
    if (!schema) return fail("Could not find schema for topic " + channel->topic);
    if (channel->metadata.count("offered_qos_profiles") == 0) return fail("no offered_qos_profiles");
    if (channel->metadata.count("topic_type_hash") == 0) return fail("no topic_type_hash");
    formats.insert(channel->messageEncoding);
    auto count = stats->channelMessageCounts.count(id) ? stats->channelMessageCounts.at(id) : 0;
    std::cout << "topic " << channel->topic << " " << schema->name << " " << schema->encoding << " "
              << channel->messageEncoding << " " << count << std::endl;
  }
  if (formats.size() > 1) return fail("topics with different serialization formats");

  bool indexed = false;
  for (const auto& chunk : reader.chunkIndexes()) indexed = indexed || chunk.messageIndexLength > 0;
  if (!indexed) return fail("no message indexes");

  mcap::ReadMessageOptions options;
  options.startTime = 0;
  options.endTime = mcap::MaxTime;
  options.readOrder = mcap::ReadMessageOptions::ReadOrder::LogTimeOrder;
  bool problem = false;
  auto on_problem = [&](const mcap::Status& s) {
    std::cout << "problem " << s.message << std::endl;
    problem = true;
  };
  uint64_t n = 0;
  mcap::Timestamp last = 0;
  for (const auto& view : reader.readMessages(on_problem, options)) {
    if (view.message.logTime < last) return fail("not in log-time order");
    last = view.message.logTime;
    ++n;
  }
  if (problem) return fail("problems while reading messages");
  std::cout << "read_messages " << n << std::endl;
  if (n != stats->messageCount) return fail("read count differs from Statistics");
  std::cout << "OK" << std::endl;
  return 0;
}
