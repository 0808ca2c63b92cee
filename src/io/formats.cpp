#include "io/formats.h"

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string_view>
#include <system_error>
#include <utility>
#include <vector>

#include "util/atomic_file.h"

namespace defom::io {

namespace fs = std::filesystem;

namespace {

[[noreturn]] void fail(const std::string& name, const std::string& what) {
  throw FormatError(name + ": " + what);
}

bool host_is_little_endian() {
  const std::uint16_t one = 1;
  unsigned char first = 0;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

// Printable form of a few bytes for error messages.
std::string printable(std::string_view s, std::size_t max_len = 16) {
  std::string out;
  for (std::size_t i = 0; i < s.size() && i < max_len; ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f && c != '\\' && c != '\'') {
      out += static_cast<char>(c);
    } else {
      static const char* hex = "0123456789abcdef";
      out += "\\x";
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  if (s.size() > max_len) out += "...";
  return out;
}

std::string depth_name(int depth) {
  switch (depth) {
    case CV_8U:
      return "8-bit";
    case CV_8S:
      return "8-bit signed";
    case CV_16U:
      return "16-bit";
    case CV_16S:
      return "16-bit signed";
    case CV_32S:
      return "32-bit integer";
    case CV_32F:
      return "32-bit float";
    case CV_64F:
      return "64-bit float";
    default:
      return "depth " + std::to_string(depth);
  }
}

std::string describe(const cv::Mat& m) {
  return depth_name(m.depth()) + " " + std::to_string(m.channels()) + "-channel " +
         std::to_string(m.cols) + "x" + std::to_string(m.rows) + " image";
}

// Throws unless `path` is an existing regular file; returns its size.
std::uintmax_t require_regular_file(const std::string& path) {
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (st.type() == fs::file_type::not_found) fail(path, "no such file");
  if (ec) fail(path, "cannot access: " + ec.message());
  if (!fs::is_regular_file(st)) fail(path, "not a regular file");
  const std::uintmax_t size = fs::file_size(path, ec);
  if (ec) fail(path, "cannot get the file size: " + ec.message());
  return size;
}

std::ifstream open_binary(const std::string& path) {
  errno = 0;
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    const int err = errno;
    fail(path, std::string("cannot open: ") + (err != 0 ? std::strerror(err) : "unknown error"));
  }
  return in;
}

// Reads up to `n` bytes from the start of `path` (fewer if the file is shorter).
std::string read_prefix(const std::string& path, std::size_t n) {
  std::ifstream in = open_binary(path);
  std::string buf(n, '\0');
  in.read(buf.data(), static_cast<std::streamsize>(n));
  buf.resize(static_cast<std::size_t>(in.gcount()));
  return buf;
}

void atomic_write_bytes(const std::string& path, const std::string& bytes) {
  try {
    util::write_file_atomic(path, bytes);
  } catch (const FormatError&) {
    throw;
  } catch (const std::exception& e) {
    throw FormatError(e.what());  // the message already starts with the path
  }
}

// ---- PFM -------------------------------------------------------------------------------------

struct PfmHeader {
  int width = 0;
  int height = 0;
  int channels = 0;
  bool little_endian = true;
  std::size_t data_offset = 0;
};

bool is_space(char c) {
  return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

// Parses the header from the first `n` bytes `p` of a PFM file; `more_follows` tells whether the
// file continues beyond those bytes (then running out of bytes means the header is too long).
PfmHeader parse_pfm_header(const char* p, std::size_t n, bool more_follows,
                           const std::string& name) {
  if (n > kMaxPfmHeaderBytes) {
    n = kMaxPfmHeaderBytes;
    more_follows = true;
  }
  auto out_of_bytes = [&]() {
    if (more_follows) {
      fail(name,
           "malformed PFM header: longer than " + std::to_string(kMaxPfmHeaderBytes) + " bytes");
    }
    fail(name, n == 0 ? "empty file (expected a PFM header)" : "truncated PFM header");
  };

  // Magic: "PF" or "Pf" followed by whitespace.
  const std::string_view all(p, n);
  auto bad_magic = [&]() {
    fail(name, "bad magic: expected 'PF' or 'Pf', got '" + printable(all.substr(0, 4), 4) + "'");
  };
  if (n == 0) out_of_bytes();
  if (p[0] != 'P') bad_magic();
  if (n < 2) out_of_bytes();
  if (p[1] != 'F' && p[1] != 'f') bad_magic();
  if (n < 3) out_of_bytes();
  if (!is_space(p[2])) bad_magic();

  PfmHeader h;
  h.channels = p[1] == 'F' ? 3 : 1;
  std::size_t pos = 2;
  constexpr std::size_t kMaxToken = 64;

  // Next whitespace-delimited token; it must be followed by a whitespace byte.
  auto next_token = [&](const char* what) -> std::string_view {
    for (;;) {
      while (pos < n && is_space(p[pos])) ++pos;
      if (pos < n && p[pos] == '#') {
        while (pos < n && p[pos] != '\n') ++pos;
        continue;
      }
      break;
    }
    if (pos >= n) out_of_bytes();
    const std::size_t start = pos;
    while (pos < n && !is_space(p[pos]) && pos - start <= kMaxToken) ++pos;
    if (pos - start > kMaxToken) {
      fail(name, std::string("malformed PFM header: ") + what + " '" +
                     printable(all.substr(start, kMaxToken)) + "' is too long");
    }
    if (pos >= n) out_of_bytes();
    return all.substr(start, pos - start);
  };

  auto parse_dim = [&](const char* what) -> int {
    const std::string_view tok = next_token(what);
    std::size_t i = 0;
    const bool negative = tok[0] == '-';
    if (negative) i = 1;
    if (i == tok.size()) {
      fail(name, std::string("malformed PFM header: ") + what + " '" + printable(tok) +
                     "' is not an integer");
    }
    long long v = 0;
    for (; i < tok.size(); ++i) {
      if (tok[i] < '0' || tok[i] > '9') {
        fail(name, std::string("malformed PFM header: ") + what + " '" + printable(tok) +
                       "' is not an integer");
      }
      if (v < 1000000000000LL) v = v * 10 + (tok[i] - '0');  // saturates, still > kMaxDim
    }
    if (negative || v == 0) {
      fail(name,
           std::string("invalid PFM ") + what + " " + std::string(tok) + ": must be positive");
    }
    if (v > kMaxDim) {
      fail(name, std::string("PFM ") + what + " " + std::string(tok) + " exceeds the limit of " +
                     std::to_string(kMaxDim));
    }
    return static_cast<int>(v);
  };

  h.width = parse_dim("width");
  h.height = parse_dim("height");

  const std::string_view stok = next_token("scale");
  double scale = 0.0;
  const auto [ptr, ec] = std::from_chars(stok.data(), stok.data() + stok.size(), scale);
  if (ec != std::errc() || ptr != stok.data() + stok.size()) {
    fail(name, "malformed PFM header: scale '" + printable(stok) + "' is not a number");
  }
  if (!std::isfinite(scale) || scale == 0.0) {
    fail(name, "invalid PFM scale " + std::string(stok) +
                   ": must be finite and non-zero (its sign gives the byte order)");
  }
  h.little_endian = scale < 0.0;

  // Exactly one whitespace byte ends the header ("\r\n" from Windows writers counts as one).
  h.data_offset = pos + 1;
  if (p[pos] == '\r' && pos + 1 < n && p[pos + 1] == '\n') h.data_offset = pos + 2;

  const long long elements = static_cast<long long>(h.width) * h.height * h.channels;
  if (elements > kMaxElements) {
    fail(name, "PFM size " + std::to_string(h.width) + "x" + std::to_string(h.height) + "x" +
                   std::to_string(h.channels) + " = " + std::to_string(elements) +
                   " values exceeds the limit of " + std::to_string(kMaxElements));
  }
  return h;
}

std::size_t pfm_data_bytes(const PfmHeader& h) {
  return static_cast<std::size_t>(h.width) * h.height * h.channels * sizeof(float);
}

void check_pfm_data_size(const PfmHeader& h, std::uintmax_t available, const std::string& name) {
  const std::size_t need = pfm_data_bytes(h);
  if (available < need) {
    fail(name, "truncated data: expected " + std::to_string(need) + " bytes of float32, got " +
                   std::to_string(available));
  }
}

void swap_bytes_4(unsigned char* p, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i, p += 4) {
    std::swap(p[0], p[3]);
    std::swap(p[1], p[2]);
  }
}

// ---- images ----------------------------------------------------------------------------------

// Rejects PNGs whose IHDR promises an absurd size before OpenCV allocates anything: beyond the
// limits, or more pixel rows than `file_size` bytes can hold (deflate cannot compress better than
// 1032:1), which would otherwise let a 70-byte file make OpenCV allocate up to 1 GB.
void check_png_dimensions(const std::string& head, const std::string& path,
                          std::uintmax_t file_size) {
  static const char kSig[8] = {'\x89', 'P', 'N', 'G', '\r', '\n', '\x1a', '\n'};
  if (head.size() < 26 || std::memcmp(head.data(), kSig, 8) != 0) return;
  if (head.compare(12, 4, "IHDR") != 0) return;  // let the decoder report it
  auto be32 = [&](std::size_t at) {
    std::uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v = (v << 8) | static_cast<unsigned char>(head[at + i]);
    return static_cast<long long>(v);
  };
  const long long w = be32(16);
  const long long h = be32(20);
  const int color_type = static_cast<unsigned char>(head[25]);
  const long long channels = color_type == 0 ? 1 : color_type == 4 || color_type == 6 ? 4 : 3;
  if (w <= 0 || h <= 0 || w > kMaxDim || h > kMaxDim || w * h * channels > kMaxElements) {
    fail(path, "PNG size " + std::to_string(w) + "x" + std::to_string(h) +
                   " is invalid or exceeds the limits (" + std::to_string(kMaxDim) + " per side, " +
                   std::to_string(kMaxElements) + " values)");
  }
  const long long bit_depth = static_cast<unsigned char>(head[24]);
  const long long samples = color_type == 2 ? 3 : color_type == 4 ? 2 : color_type == 6 ? 4 : 1;
  const long long min_data = h * ((w * samples * bit_depth + 7) / 8 + 1);  // rows + filter bytes
  if (min_data > 1100LL * static_cast<long long>(file_size) + 65536) {
    fail(path, "PNG size " + std::to_string(w) + "x" + std::to_string(h) + " needs " +
                   std::to_string(min_data) + " bytes of pixel data, more than a file of " +
                   std::to_string(file_size) + " bytes can hold (truncated or corrupt)");
  }
}

// The formats the data sets use (PNG, JPEG; OpenEXR for 3D Ken Burns). cv::imread picks its
// decoder by sniffing the content and would also try others (DICOM through GDCM, JPEG 2000,
// PNM, ...): GDCM aborts the whole process on malformed input instead of failing (found by
// fuzz/fuzz_png_disparity on a PNG with a damaged signature and "DICM" at offset 128), and a
// 68-byte PBM header made OpenCV allocate and clear about 1 GB (a 14 s input for the fuzzer).
bool has_known_image_magic(const std::string& head) {
  auto starts = [&](const char* magic, std::size_t n) {
    return head.size() >= n && std::memcmp(head.data(), magic, n) == 0;
  };
  return starts("\x89PNG\r\n\x1a\n", 8) || starts("\xff\xd8\xff", 3) || starts("v/1\x01", 4);
}

cv::Mat imread_checked(const std::string& path, int flags) {
  const std::uintmax_t size = require_regular_file(path);
  if (size == 0) fail(path, "empty file");
  const std::string head = read_prefix(path, 32);
  if (!has_known_image_magic(head)) {
    fail(path, "cannot decode image: unknown or unsupported format (starts with '" +
                   printable(head, 8) + "'; expected PNG, JPEG or OpenEXR)");
  }
  check_png_dimensions(head, path, size);
  cv::Mat m;
  try {
    m = cv::imread(path, flags);
  } catch (const cv::Exception& e) {
    fail(path, std::string("cannot decode image: ") + e.what());
  }
  if (m.empty()) fail(path, "cannot decode image (unknown format, or corrupt or truncated data)");
  return m;
}

std::string encode_png_bytes(const cv::Mat& img, const std::string& path) {
  if (img.empty()) fail(path, "cannot write an empty image");
  if (img.dims != 2) fail(path, "cannot write a " + std::to_string(img.dims) + "-D array as PNG");
  if (img.depth() != CV_8U && img.depth() != CV_16U) {
    fail(path, "PNG needs 8-bit or 16-bit samples, got " + describe(img));
  }
  const int c = img.channels();
  if (c != 1 && c != 3 && c != 4) fail(path, "PNG needs 1, 3 or 4 channels, got " + describe(img));
  std::vector<unsigned char> buf;
  bool ok = false;
  try {
    ok = cv::imencode(".png", img, buf);
  } catch (const cv::Exception& e) {
    fail(path, std::string("PNG encoding failed: ") + e.what());
  }
  if (!ok || buf.empty()) fail(path, "PNG encoding failed");
  return std::string(reinterpret_cast<const char*>(buf.data()), buf.size());
}

void fill_valid(const cv::Mat& values, cv::Mat* valid) {
  if (valid == nullptr) return;
  *valid = cv::Mat(values.size(), CV_32FC1);
  for (int y = 0; y < values.rows; ++y) {
    const float* v = values.ptr<float>(y);
    float* o = valid->ptr<float>(y);
    for (int x = 0; x < values.cols; ++x) o[x] = v[x] > 0.0f ? 1.0f : 0.0f;
  }
}

}  // namespace

// ---- helpers ---------------------------------------------------------------------------------

bool file_exists(const std::string& path) {
  std::error_code ec;
  return fs::is_regular_file(path, ec);
}

std::string read_file_bytes(const std::string& path, std::size_t max_bytes) {
  const std::uintmax_t size = require_regular_file(path);
  if (size > max_bytes) {
    fail(path, "file of " + std::to_string(size) + " bytes exceeds the limit of " +
                   std::to_string(max_bytes));
  }
  std::ifstream in = open_binary(path);
  std::string bytes(static_cast<std::size_t>(size), '\0');
  in.read(bytes.data(), static_cast<std::streamsize>(size));
  if (static_cast<std::uintmax_t>(in.gcount()) != size) {
    fail(path, "read error: got " + std::to_string(in.gcount()) + " of " + std::to_string(size) +
                   " bytes");
  }
  return bytes;
}

// ---- PFM -------------------------------------------------------------------------------------

cv::Mat decode_pfm(const std::string& bytes, const std::string& name) {
  const PfmHeader h = parse_pfm_header(bytes.data(), bytes.size(), false, name);
  check_pfm_data_size(h, bytes.size() - h.data_offset, name);
  cv::Mat m(h.height, h.width, CV_32FC(h.channels));
  const std::size_t row_bytes = static_cast<std::size_t>(h.width) * h.channels * sizeof(float);
  const bool swap = h.little_endian != host_is_little_endian();
  const char* src = bytes.data() + h.data_offset;
  for (int i = 0; i < h.height; ++i, src += row_bytes) {
    unsigned char* dst = m.ptr<unsigned char>(h.height - 1 - i);  // stored bottom-to-top
    std::memcpy(dst, src, row_bytes);
    if (swap) swap_bytes_4(dst, row_bytes / 4);
  }
  return m;
}

cv::Mat read_pfm(const std::string& path) {
  const std::uintmax_t size = require_regular_file(path);
  const std::string head = read_prefix(path, kMaxPfmHeaderBytes);
  const PfmHeader h = parse_pfm_header(head.data(), head.size(), size > head.size(), path);
  check_pfm_data_size(h, size - h.data_offset, path);

  std::ifstream in = open_binary(path);
  in.seekg(static_cast<std::streamoff>(h.data_offset));
  cv::Mat m(h.height, h.width, CV_32FC(h.channels));
  const std::size_t row_bytes = static_cast<std::size_t>(h.width) * h.channels * sizeof(float);
  const bool swap = h.little_endian != host_is_little_endian();
  for (int i = 0; i < h.height; ++i) {
    unsigned char* dst = m.ptr<unsigned char>(h.height - 1 - i);  // stored bottom-to-top
    in.read(reinterpret_cast<char*>(dst), static_cast<std::streamsize>(row_bytes));
    if (static_cast<std::size_t>(in.gcount()) != row_bytes) {
      fail(path, "truncated data: read error at row " + std::to_string(i) + " of " +
                     std::to_string(h.height) + " (file changed while reading?)");
    }
    if (swap) swap_bytes_4(dst, row_bytes / 4);
  }
  return m;
}

std::string encode_pfm(const cv::Mat& m, bool little_endian, const std::string& name) {
  if (m.empty()) fail(name, "cannot write an empty map as PFM");
  if (m.dims != 2 || (m.type() != CV_32FC1 && m.type() != CV_32FC3)) {
    fail(name, "PFM needs CV_32FC1 or CV_32FC3, got " + describe(m));
  }
  const int c = m.channels();
  const std::string header = std::string(c == 3 ? "PF" : "Pf") + "\n" + std::to_string(m.cols) +
                             " " + std::to_string(m.rows) + "\n" +
                             (little_endian ? "-1.0" : "1.0") + "\n";
  const std::size_t row_bytes = static_cast<std::size_t>(m.cols) * c * sizeof(float);
  std::string out(header.size() + row_bytes * m.rows, '\0');
  std::memcpy(out.data(), header.data(), header.size());
  const bool swap = little_endian != host_is_little_endian();
  unsigned char* dst = reinterpret_cast<unsigned char*>(out.data()) + header.size();
  for (int i = 0; i < m.rows; ++i, dst += row_bytes) {
    std::memcpy(dst, m.ptr<unsigned char>(m.rows - 1 - i), row_bytes);  // bottom-to-top
    if (swap) swap_bytes_4(dst, row_bytes / 4);
  }
  return out;
}

void write_pfm(const std::string& path, const cv::Mat& m, bool little_endian) {
  atomic_write_bytes(path, encode_pfm(m, little_endian, path));
}

cv::Mat imread_safe(const std::string& path, int flags) { return imread_checked(path, flags); }

// ---- PNG disparity ---------------------------------------------------------------------------

cv::Mat read_disparity_png16(const std::string& path, double divisor, cv::Mat* valid) {
  if (!std::isfinite(divisor) || divisor <= 0.0) {
    fail(path, "invalid disparity divisor " + std::to_string(divisor) + ": must be positive");
  }
  const cv::Mat raw = imread_checked(path, cv::IMREAD_UNCHANGED);
  if (raw.depth() != CV_16U || raw.channels() != 1) {
    fail(path, "expected a 16-bit single-channel PNG disparity map, got a " + describe(raw));
  }
  cv::Mat disp(raw.size(), CV_32FC1);
  for (int y = 0; y < raw.rows; ++y) {
    const std::uint16_t* r = raw.ptr<std::uint16_t>(y);
    float* d = disp.ptr<float>(y);
    // In double then rounded once to float, like numpy's `png / 256.0` in the reference.
    for (int x = 0; x < raw.cols; ++x) d[x] = static_cast<float>(r[x] / divisor);
  }
  fill_valid(disp, valid);
  return disp;
}

void write_disparity_png16(const std::string& path, const cv::Mat& disp, double scale) {
  if (!std::isfinite(scale) || scale <= 0.0) {
    fail(path, "invalid disparity scale " + std::to_string(scale) + ": must be positive");
  }
  if (disp.empty()) fail(path, "cannot write an empty disparity map");
  if (disp.dims != 2 || disp.channels() != 1 ||
      (disp.depth() != CV_32F && disp.depth() != CV_64F)) {
    fail(path, "disparity PNG needs a single-channel CV_32F or CV_64F map, got " + describe(disp));
  }
  cv::Mat d64;
  disp.convertTo(d64, CV_64F);
  cv::Mat out(disp.size(), CV_16UC1);
  for (int y = 0; y < d64.rows; ++y) {
    const double* s = d64.ptr<double>(y);
    std::uint16_t* o = out.ptr<std::uint16_t>(y);
    for (int x = 0; x < d64.cols; ++x) {
      const double v = s[x] * scale;
      if (!std::isfinite(s[x]) || !(v > 0.0)) {
        o[x] = 0;  // negative, NaN, inf: invalid
      } else {
        o[x] = static_cast<std::uint16_t>(std::min(std::floor(v + 0.5), 65535.0));
      }
    }
  }
  atomic_write_bytes(path, encode_png_bytes(out, path));
}

cv::Mat read_disparity_png8(const std::string& path, cv::Mat* valid) {
  const cv::Mat raw = imread_checked(path, cv::IMREAD_UNCHANGED);
  if (raw.depth() != CV_8U) {
    fail(path, "expected an 8-bit PNG disparity map, got a " + describe(raw) +
                   (raw.depth() == CV_16U ? " (use read_disparity_png16)" : ""));
  }
  cv::Mat gray;
  const int c = raw.channels();
  if (c == 1) {
    gray = raw;
  } else if (c == 2) {
    cv::extractChannel(raw, gray, 0);  // gray + alpha
  } else if (c == 3 || c == 4) {
    std::vector<cv::Mat> ch;
    cv::split(raw, ch);
    if (cv::countNonZero(ch[0] != ch[1]) != 0 || cv::countNonZero(ch[0] != ch[2]) != 0) {
      fail(path, "expected a gray disparity map, got a " + describe(raw) +
                     " whose color channels differ");
    }
    gray = ch[0];
  } else {
    fail(path, "expected a gray disparity map, got a " + describe(raw));
  }
  cv::Mat disp;
  gray.convertTo(disp, CV_32F);
  fill_valid(disp, valid);
  return disp;
}

// ---- images ----------------------------------------------------------------------------------

cv::Mat read_image_rgb(const std::string& path) {
  const cv::Mat raw = imread_checked(path, cv::IMREAD_UNCHANGED);
  if (raw.depth() != CV_8U && raw.depth() != CV_16U) {
    fail(path, "unsupported image: " + describe(raw) + " (expected 8-bit or 16-bit samples)");
  }
  cv::Mat rgb;
  switch (raw.channels()) {
    case 1:
      cv::cvtColor(raw, rgb, cv::COLOR_GRAY2RGB);
      break;
    case 2: {
      cv::Mat gray;
      cv::extractChannel(raw, gray, 0);
      cv::cvtColor(gray, rgb, cv::COLOR_GRAY2RGB);
      break;
    }
    case 3:
      cv::cvtColor(raw, rgb, cv::COLOR_BGR2RGB);
      break;
    case 4:
      cv::cvtColor(raw, rgb, cv::COLOR_BGRA2RGB);
      break;
    default:
      fail(path, "unsupported image: " + describe(raw));
  }
  cv::Mat out(rgb.size(), CV_32FC3);
  if (rgb.depth() == CV_8U) {
    rgb.convertTo(out, CV_32F);
  } else {
    for (int y = 0; y < rgb.rows; ++y) {
      const std::uint16_t* s = rgb.ptr<std::uint16_t>(y);
      float* o = out.ptr<float>(y);
      for (int x = 0; x < rgb.cols * 3; ++x) o[x] = static_cast<float>(s[x]) / 257.0f;
    }
  }
  return out;
}

void write_png(const std::string& path, const cv::Mat& img) {
  atomic_write_bytes(path, encode_png_bytes(img, path));
}

void write_image_rgb(const std::string& path, const cv::Mat& rgb) {
  if (rgb.empty()) fail(path, "cannot write an empty image");
  if (rgb.channels() != 1 && rgb.channels() != 3) {
    fail(path, "write_image_rgb needs a 1- or 3-channel image, got " + describe(rgb));
  }
  cv::Mat u8;
  rgb.convertTo(u8, CV_8U);  // rounds and saturates
  if (u8.channels() == 3) cv::cvtColor(u8, u8, cv::COLOR_RGB2BGR);
  atomic_write_bytes(path, encode_png_bytes(u8, path));
}

}  // namespace defom::io
