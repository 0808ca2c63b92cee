// Hostile PNG headers for the readers of io/formats.h: a tiny file whose IHDR (with a valid CRC,
// so libpng accepts it) claims a picture within the size limits but far larger than its bytes
// can hold. Before the fix OpenCV allocated the claimed picture (800 MB for a 69-byte file)
// before finding the data truncated; now the header is refused first. Real files at the best
// compression deflate can do still load.
#include <gtest/gtest.h>
#include <sys/resource.h>

#include <cstdint>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "io/formats.h"
#include "test_util.h"

namespace {

using defom::testing::crc32;

std::string be32(uint32_t v) {
  return {static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8),
          static_cast<char>(v)};
}

std::string chunk(const std::string& type, const std::string& data) {
  return be32(static_cast<uint32_t>(data.size())) + type + data + be32(crc32(type + data));
}

// A PNG with the given IHDR and one IDAT holding 64 zero bytes (a stored zlib block).
std::string claimed_png(uint32_t w, uint32_t h, int bit_depth, int color_type) {
  const std::string ihdr = be32(w) + be32(h) + static_cast<char>(bit_depth) +
                           static_cast<char>(color_type) + std::string(3, '\0');
  std::string z = "\x78\x01\x01";
  z += std::string("\x40\x00\xbf\xff", 4);  // LEN 64, NLEN
  z += std::string(64, '\0');
  z += be32(64 << 16 | 1);  // adler32 of 64 zeros: a = 1, b = 64
  return std::string("\x89PNG\r\n\x1a\n", 8) + chunk("IHDR", ihdr) + chunk("IDAT", z) +
         chunk("IEND", "");
}

long max_rss_kb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss;
}

}  // namespace

TEST(FormatsHostile, TinyPngClaimingAHugePictureIsRefusedBeforeDecoding) {
  defom::testing::TempDir dir("formats_hostile");
  struct Case {
    uint32_t w, h;
    int depth, type;
  };
  // 16-bit gray 20000^2 (800 MB), 16-bit RGBA 11000^2 (968 MB), 8-bit RGB 13000^2 (507 MB).
  for (const Case& c :
       {Case{20000, 20000, 16, 0}, Case{11000, 11000, 16, 6}, Case{13000, 13000, 8, 2}}) {
    const std::string path = dir.file("claim.png");
    std::ofstream(path, std::ios::binary) << claimed_png(c.w, c.h, c.depth, c.type);
    const long before = max_rss_kb();
    auto expect_refused = [&](auto&& read) {
      try {
        read();
        ADD_FAILURE() << "read a " << c.w << "x" << c.h << " PNG from a tiny file";
      } catch (const defom::io::FormatError& e) {
        const std::string msg = e.what();
        EXPECT_EQ(msg.rfind(path + ": ", 0), 0u) << msg;
        EXPECT_NE(msg.find("more than a file of"), std::string::npos) << msg;
      }
    };
    expect_refused([&] { defom::io::read_disparity_png16(path, 256.0); });
    expect_refused([&] { defom::io::read_disparity_png8(path); });
    expect_refused([&] { defom::io::read_image_rgb(path); });
    EXPECT_LT(max_rss_kb() - before, 64 * 1024) << c.w << "x" << c.h;
  }
}

TEST(FormatsHostile, MaximallyCompressedRealPngsStillLoad) {
  defom::testing::TempDir dir("formats_hostile");
  // All zeros at zlib level 9: about the best ratio deflate achieves (~1000:1).
  const std::string path = dir.file("zeros.png");
  std::vector<unsigned char> buf;
  ASSERT_TRUE(cv::imencode(".png", cv::Mat::zeros(3000, 4000, CV_16UC1), buf,
                           {cv::IMWRITE_PNG_COMPRESSION, 9}));
  std::ofstream(path, std::ios::binary)
      .write(reinterpret_cast<const char*>(buf.data()), static_cast<std::streamsize>(buf.size()));
  const cv::Mat d = defom::io::read_disparity_png16(path, 256.0);
  EXPECT_EQ(d.size(), cv::Size(4000, 3000));
  EXPECT_EQ(cv::countNonZero(d), 0);
  ASSERT_TRUE(cv::imencode(".png", cv::Mat::zeros(3000, 4000, CV_8UC1), buf,
                           {cv::IMWRITE_PNG_COMPRESSION, 9}));
  std::ofstream(path, std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(buf.data()), static_cast<std::streamsize>(buf.size()));
  EXPECT_EQ(defom::io::read_disparity_png8(path).size(), cv::Size(4000, 3000));
}

TEST(FormatsHostile, FilesOfOtherFormatsNeverReachOpenCvsSniffing) {
  // A PNG whose signature is damaged and which carries "DICM" at offset 128: cv::imread hands it
  // to GDCM, whose assertion aborted the process (fuzz/fuzz_png_disparity). Now it is an error.
  defom::testing::TempDir dir("formats_hostile");
  std::string bytes = std::string("\x89PNG\r\x1a\x1a\n", 8) + std::string(120, '\0') + "DICM";
  bytes += std::string(1, '\0');
  const std::string path = dir.file("dicom.png");
  std::ofstream(path, std::ios::binary) << bytes;
  for (int i = 0; i < 3; ++i) {
    try {
      if (i == 0) defom::io::read_image_rgb(path);
      if (i == 1) defom::io::read_disparity_png16(path, 256.0);
      if (i == 2) defom::io::imread_safe(path, cv::IMREAD_UNCHANGED);
      ADD_FAILURE() << "read " << path;
    } catch (const defom::io::FormatError& e) {
      EXPECT_NE(std::string(e.what()).find("unknown or unsupported format"), std::string::npos)
          << e.what();
    }
  }
}
