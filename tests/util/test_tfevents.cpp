#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <regex>
#include <stdexcept>
#include <string>
#include <vector>

#include "test_util.h"
#include "util/tfevents.h"

namespace fs = std::filesystem;
using defom::testing::slurp;
using defom::testing::TempDir;
using namespace defom::util;

using defom::testing::Contains;
using defom::testing::spit;

namespace {

std::string hex_bytes(const std::string& hex) {
  std::string out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) {
    out.push_back(static_cast<char>(std::stoi(hex.substr(i, 2), nullptr, 16)));
  }
  return out;
}

// Start offsets of the records of a well-formed TFRecord byte string.
std::vector<size_t> record_offsets(const std::string& bytes) {
  std::vector<size_t> out;
  size_t off = 0;
  while (off + 12 <= bytes.size()) {
    out.push_back(off);
    uint64_t len = 0;
    for (int i = 0; i < 8; ++i)
      len |= static_cast<uint64_t>(static_cast<uint8_t>(bytes[off + i])) << (8 * i);
    off += 12 + len + 4;
  }
  EXPECT_EQ(off, bytes.size());
  return out;
}

std::string read_error(const std::string& path) {
  try {
    read_events(path);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

// Writes a small event file and returns its path.
std::string write_sample(const TempDir& dir, std::vector<ScalarEvent>* expected = nullptr) {
  std::string path;
  EventWriter w(dir.file("run"));
  path = w.path();
  for (int64_t step = 0; step < 3; ++step) {
    const double t = 1700000000.25 + static_cast<double>(step);
    w.add_scalar("train/loss", 3.0 - 0.5 * static_cast<double>(step), step, t);
    w.add_scalar("train/epe", 0.125 * static_cast<double>(step + 1), step, t);
    w.flush();
    if (expected != nullptr) {
      expected->push_back({t, step, "train/loss", static_cast<float>(3.0 - 0.5 * step)});
      expected->push_back({t, step, "train/epe", static_cast<float>(0.125 * (step + 1))});
    }
  }
  return path;
}

}  // namespace

TEST(Crc32c, KnownVectors) {
  EXPECT_EQ(crc32c(std::string_view("123456789")), 0xE3069283u);
  EXPECT_EQ(crc32c(std::string(32, '\0')), 0x8A9136AAu);
  EXPECT_EQ(crc32c(std::string(32, '\xff')), 0x62A8AB43u);  // RFC 3720 B.4
  std::string ascending;
  for (int i = 0; i < 32; ++i) ascending.push_back(static_cast<char>(i));
  EXPECT_EQ(crc32c(ascending), 0x46DD794Eu);
  EXPECT_EQ(crc32c(std::string_view()), 0u);
  EXPECT_EQ(crc32c("123456789", 9), 0xE3069283u);
}

TEST(Crc32c, MaskedCrc) {
  EXPECT_EQ(mask_crc32c(0), 0xa282ead8u);
  EXPECT_EQ(mask_crc32c(0x12345678u), 0x4f730f40u);
  EXPECT_EQ(mask_crc32c(crc32c(std::string_view("123456789"))), 0xc78ab0e5u);
  for (uint32_t v : {0u, 1u, 0x12345678u, 0xFFFFFFFFu, 0xa282ead8u, 0x80000000u}) {
    EXPECT_EQ(unmask_crc32c(mask_crc32c(v)), v);
  }
}

TEST(EventEncoding, ScalarEventBytes) {
  // Event{wall_time 0.5, step 3, summary{value{tag "a", simple_value 1}}}, encoded by hand.
  const std::string expected = hex_bytes("09000000000000e03f10032a0a0a080a0161150000803f");
  EXPECT_EQ(encode_scalar_event("a", 1.0f, 3, 0.5), expected);
  // The framed record: length, masked CRC of the length, data, masked CRC of the data.
  const std::string framed = frame_record(expected);
  EXPECT_EQ(framed, hex_bytes("1700000000000000") + hex_bytes("e7cef81e") + expected +
                        hex_bytes("df8faa72"));
}

TEST(EventEncoding, FileVersionEventRoundTrip) {
  const std::string data = encode_file_version_event("brain.Event:2", 1234.5);
  const Event e = decode_event(data);
  EXPECT_EQ(e.file_version, "brain.Event:2");
  EXPECT_DOUBLE_EQ(e.wall_time, 1234.5);
  EXPECT_EQ(e.step, 0);
  EXPECT_TRUE(e.scalars.empty());
}

TEST(EventEncoding, ExtremeStepsAndValues) {
  for (int64_t step : {int64_t{0}, int64_t{1}, int64_t{127}, int64_t{128}, int64_t{-1},
                       std::numeric_limits<int64_t>::max(), std::numeric_limits<int64_t>::min()}) {
    const Event e = decode_event(encode_scalar_event("t", -2.5f, step, 1.0));
    EXPECT_EQ(e.step, step);
    ASSERT_EQ(e.scalars.size(), 1u);
    EXPECT_EQ(e.scalars[0].second, -2.5f);
  }
  const Event nan_event =
      decode_event(encode_scalar_event("n", std::numeric_limits<float>::quiet_NaN(), 5, 2.0));
  ASSERT_EQ(nan_event.scalars.size(), 1u);
  EXPECT_TRUE(std::isnan(nan_event.scalars[0].second));
  // A long tag needs a multi-byte length varint.
  const std::string long_tag(300, 'x');
  const Event long_event = decode_event(encode_scalar_event(long_tag, 1.0f, 1, 1.0));
  ASSERT_EQ(long_event.scalars.size(), 1u);
  EXPECT_EQ(long_event.scalars[0].first, long_tag);
}

TEST(EventEncoding, DecodeSkipsUnknownFieldsAndRejectsGarbage) {
  // Event with an unknown varint field 7, a Summary.Value carrying an unknown length-delimited
  // field 4 (like an image) and one Value without simple_value (ignored).
  const std::string value_a = hex_bytes("0a0161") + hex_bytes("2202abcd") + hex_bytes("15") +
                              std::string("\x00\x00\x80\x3f", 4);
  const std::string value_b = hex_bytes("0a0162") + hex_bytes("2201ff");
  std::string summary = "\x0a" + std::string(1, static_cast<char>(value_a.size())) + value_a;
  summary += "\x0a" + std::string(1, static_cast<char>(value_b.size())) + value_b;
  const std::string event = hex_bytes("3805") + hex_bytes("1009") + "\x2a" +
                            std::string(1, static_cast<char>(summary.size())) + summary;
  const Event e = decode_event(event);
  EXPECT_EQ(e.step, 9);
  ASSERT_EQ(e.scalars.size(), 1u);
  EXPECT_EQ(e.scalars[0].first, "a");
  EXPECT_EQ(e.scalars[0].second, 1.0f);

  EXPECT_THROW(decode_event(hex_bytes("10ff")), std::runtime_error);        // truncated varint
  EXPECT_THROW(decode_event(hex_bytes("0900")), std::runtime_error);        // truncated double
  EXPECT_THROW(decode_event(hex_bytes("2a05000000")), std::runtime_error);  // past the end
  EXPECT_THROW(decode_event(hex_bytes("0b")), std::runtime_error);          // group wire type
}

TEST(EventWriter, FileNameAndFirstRecord) {
  TempDir dir("tfevents");
  const std::string logdir = dir.file("a/b/run1");  // created on demand
  const double before = unix_time_now();
  std::string path;
  {
    EventWriter w(logdir);
    path = w.path();
  }
  const double after = unix_time_now();
  EXPECT_EQ(fs::path(path).parent_path(), fs::path(logdir));
  char host[256] = {};
  ASSERT_EQ(::gethostname(host, sizeof host - 1), 0);
  const std::string name = fs::path(path).filename().string();
  std::smatch m;
  ASSERT_TRUE(std::regex_match(name, m, std::regex(R"(events\.out\.tfevents\.(\d+)\.(.+))")))
      << name;
  EXPECT_EQ(m[2].str(), std::string(host));
  const long long secs = std::stoll(m[1].str());
  EXPECT_GE(secs, static_cast<long long>(before));
  EXPECT_LE(secs, static_cast<long long>(after));

  const std::vector<Event> events = read_event_records(path);
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].file_version, "brain.Event:2");
  EXPECT_GE(events[0].wall_time, before - 1e-3);
  EXPECT_LE(events[0].wall_time, after + 1e-3);
  EXPECT_TRUE(read_events(path).empty());
}

TEST(EventWriter, RoundTripSeveralScalarsAndSteps) {
  TempDir dir("tfevents");
  std::vector<ScalarEvent> expected;
  const std::string path = write_sample(dir, &expected);
  const std::vector<ScalarEvent> got = read_events(path);
  ASSERT_EQ(got.size(), expected.size());
  for (size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].tag, expected[i].tag) << i;
    EXPECT_EQ(got[i].step, expected[i].step) << i;
    EXPECT_EQ(got[i].value, expected[i].value) << i;
    EXPECT_EQ(got[i].wall_time, expected[i].wall_time) << i;  // doubles are stored exactly
  }
  // One record per scalar after the version record.
  EXPECT_EQ(read_records(path).size(), 1 + expected.size());
}

TEST(EventWriter, FlushMakesRecordsVisibleAndDefaultWallTimeIsNow) {
  TempDir dir("tfevents");
  EventWriter w(dir.file("run"));
  const double before = unix_time_now();
  w.add_scalar("lr", 2e-4, 7);
  w.flush();
  const double after = unix_time_now();
  const std::vector<ScalarEvent> got = read_events(w.path());  // while the writer is open
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].tag, "lr");
  EXPECT_EQ(got[0].step, 7);
  EXPECT_EQ(got[0].value, static_cast<float>(2e-4));
  EXPECT_GE(got[0].wall_time, before - 1e-3);
  EXPECT_LE(got[0].wall_time, after + 1e-3);
}

TEST(EventWriter, DestructorFlushes) {
  TempDir dir("tfevents");
  std::string path;
  {
    EventWriter w(dir.file("run"));
    path = w.path();
    for (int i = 0; i < 100; ++i) w.add_scalar("x", i, i, 1.0);
  }
  EXPECT_EQ(read_events(path).size(), 100u);
}

TEST(EventWriter, SecondWriterInSameDirMakesNewFile) {
  TempDir dir("tfevents");
  const std::string logdir = dir.file("run");
  EventWriter a(logdir);
  EventWriter b(logdir);  // very likely the same second: must not reuse a's file
  EventWriter c(logdir);
  EXPECT_NE(a.path(), b.path());
  EXPECT_NE(b.path(), c.path());
  EXPECT_NE(a.path(), c.path());
  a.add_scalar("x", 1, 1, 1.0);
  b.add_scalar("x", 2, 2, 1.0);
  c.add_scalar("x", 3, 3, 1.0);
  a.flush();
  b.flush();
  c.flush();
  for (const auto* w : {&a, &b, &c}) {
    EXPECT_TRUE(Contains(fs::path(w->path()).filename().string(), "tfevents"));
    EXPECT_EQ(read_events(w->path()).size(), 1u);
  }
}

TEST(EventWriter, UncreatableDirectoryThrows) {
  TempDir dir("tfevents");
  spit(dir.file("plain"), "x");
  try {
    EventWriter w(dir.file("plain/run"));
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_TRUE(Contains(std::string(e.what()), "plain/run"));
  }
}

TEST(EventFile, TruncationDetectedWithOffset) {
  TempDir dir("tfevents");
  const std::string path = write_sample(dir);
  const std::string bytes = slurp(path);
  const std::vector<size_t> offsets = record_offsets(bytes);
  ASSERT_EQ(offsets.size(), 7u);
  const std::string cut = dir.file("cut.tfevents");
  // Every cut inside the last record names that record's offset.
  const size_t last = offsets.back();
  for (size_t len = last + 1; len < bytes.size(); ++len) {
    spit(cut, bytes.substr(0, len));
    const std::string err = read_error(cut);
    EXPECT_TRUE(Contains(err, cut)) << len;
    EXPECT_TRUE(Contains(err, "record at offset " + std::to_string(last) + ":")) << len;
    EXPECT_TRUE(Contains(err, "truncated")) << len;
  }
  // A cut at a record boundary is a valid, shorter file.
  spit(cut, bytes.substr(0, last));
  EXPECT_EQ(read_events(cut).size(), 5u);
  // A truncated file in the middle.
  spit(cut, bytes.substr(0, offsets[3] + 20));
  EXPECT_TRUE(Contains(read_error(cut), "record at offset " + std::to_string(offsets[3]) + ":"));
}

TEST(EventFile, FlippedByteDetectedWithOffset) {
  TempDir dir("tfevents");
  const std::string path = write_sample(dir);
  const std::string bytes = slurp(path);
  const std::vector<size_t> offsets = record_offsets(bytes);
  const std::string bad = dir.file("bad.tfevents");
  size_t record = 0;
  for (size_t pos = 0; pos < bytes.size(); ++pos) {
    while (record + 1 < offsets.size() && offsets[record + 1] <= pos) ++record;
    std::string corrupt = bytes;
    corrupt[pos] = static_cast<char>(corrupt[pos] ^ 0x01);
    spit(bad, corrupt);
    const std::string err = read_error(bad);
    EXPECT_TRUE(Contains(err, bad)) << pos;
    EXPECT_TRUE(Contains(err, "record at offset " + std::to_string(offsets[record]) + ":"))
        << "byte " << pos << ": " << err;
    const size_t in_record = pos - offsets[record];
    EXPECT_TRUE(Contains(err, in_record < 12 ? "length CRC mismatch" : "data CRC mismatch"))
        << "byte " << pos << ": " << err;
  }
}

TEST(EventFile, MissingFileAndValidCrcGarbage) {
  TempDir dir("tfevents");
  EXPECT_TRUE(Contains(read_error(dir.file("nope")), "nope"));
  // A record whose CRCs are right but whose data is not an Event.
  const std::string path = dir.file("garbage.tfevents");
  spit(path, frame_record(encode_file_version_event("brain.Event:2", 1.0)) +
                 frame_record(hex_bytes("10ff")));
  const std::string err = read_error(path);
  EXPECT_TRUE(Contains(err, path));
  EXPECT_TRUE(Contains(
      err,
      "record at offset " +
          std::to_string(frame_record(encode_file_version_event("brain.Event:2", 1.0)).size()) +
          ":"));
  EXPECT_TRUE(Contains(err, "varint"));
}
