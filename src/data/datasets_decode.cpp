// Decoding of the ground-truth encodings and of one listed sample (datasets.h).
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "data/datasets.h"
#include "data/datasets_util.h"
#include "io/formats.h"

namespace defom::data {

namespace {

using detail::fail;

std::string size_str(const cv::Mat& m) {
  return std::to_string(m.cols) + "x" + std::to_string(m.rows);
}

std::string dataset_of(const SampleFiles& f) { return f.dataset.empty() ? "dataset" : f.dataset; }

// Throws a FormatError naming the file (caught and prefixed by the dataset name by callers).
[[noreturn]] void bad_file(const std::string& path, const std::string& what) {
  throw io::FormatError(path + ": " + what);
}

// Through io::imread_safe: cv::imread's format sniffing reached decoders that abort the process
// on malformed input, and tiny headers claimed gigabytes (both found by fuzz/).
cv::Mat imread_or_throw(const std::string& path, int flags) {
  if (!io::file_exists(path)) bad_file(path, "no such file");
  return io::imread_safe(path, flags);
}

// 1 where `keep(value)`, else 0.
template <typename Pred>
cv::Mat mask_where(const cv::Mat& disp, Pred keep) {
  cv::Mat valid(disp.size(), CV_32FC1);
  for (int y = 0; y < disp.rows; ++y) {
    const float* d = disp.ptr<float>(y);
    float* v = valid.ptr<float>(y);
    for (int x = 0; x < disp.cols; ++x) v[x] = keep(d[x]) ? 1.0f : 0.0f;
  }
  return valid;
}

cv::Mat finite_positive(const cv::Mat& disp) {
  return mask_where(disp, [](float d) { return std::isfinite(d) && d > 0.0f; });
}

cv::Mat read_u16_gray(const std::string& path, const char* what) {
  const cv::Mat raw = imread_or_throw(path, cv::IMREAD_UNCHANGED);
  if (raw.depth() != CV_16U || raw.channels() != 1) {
    bad_file(path, std::string("expected a 16-bit single-channel PNG ") + what + ", got " +
                       std::to_string(raw.channels()) + " channel(s) of OpenCV depth " +
                       std::to_string(raw.depth()));
  }
  return raw;
}

// The extra mask as float values (gray; color masks converted to gray).
cv::Mat read_mask(const std::string& path) {
  const cv::Mat raw = imread_or_throw(path, cv::IMREAD_UNCHANGED);
  cv::Mat gray;
  switch (raw.channels()) {
    case 1:
      gray = raw;
      break;
    case 3:
      cv::cvtColor(raw, gray, cv::COLOR_BGR2GRAY);
      break;
    case 4:
      cv::cvtColor(raw, gray, cv::COLOR_BGRA2GRAY);
      break;
    default:
      bad_file(path, "unsupported mask with " + std::to_string(raw.channels()) + " channels");
  }
  cv::Mat out;
  gray.convertTo(out, CV_32F);
  return out;
}

nlohmann::json read_json(const std::string& path) {
  const std::string text = io::read_file_bytes(path, std::size_t(64) << 20);
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    bad_file(path, std::string("invalid JSON: ") + e.what());
  }
}

double falling_things_fx(const std::string& json_path) {
  const nlohmann::json j = read_json(json_path);
  try {
    const auto& fx = j.at("camera_settings").at(0).at("intrinsic_settings").at("fx");
    if (!fx.is_number())
      bad_file(json_path, "camera_settings[0].intrinsic_settings.fx is not a number");
    const double v = fx.get<double>();
    if (!std::isfinite(v) || v <= 0)
      bad_file(json_path, "camera_settings[0].intrinsic_settings.fx must be > 0");
    return v;
  } catch (const nlohmann::json::exception&) {
    bad_file(json_path, "missing camera_settings[0].intrinsic_settings.fx");
  }
}

double kenburns_fov_degrees(const std::string& json_path) {
  const nlohmann::json j = read_json(json_path);
  if (!j.is_object() || !j.contains("fltFov") || !j["fltFov"].is_number()) {
    bad_file(json_path, "missing number 'fltFov'");
  }
  const double fov = j["fltFov"].get<double>();
  if (!(fov > 0 && fov < 180)) bad_file(json_path, "fltFov must be in (0, 180) degrees");
  return fov;
}

cv::Mat to_float32(const cv::Mat& m) {
  if (m.depth() == CV_32F) return m;
  cv::Mat out;
  m.convertTo(out, CV_32F);
  return out;
}

std::string lower_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext;
}

// The first channel of an EXR file (OpenCV's OpenEXR codec, enabled on first use).
cv::Mat read_exr_first_channel(const std::string& path) {
  ensure_openexr_enabled();
  const cv::Mat raw = imread_or_throw(path, cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR);
  if (raw.channels() == 1) return raw;
  cv::Mat first;
  cv::extractChannel(raw, first, 0);
  return first;
}

// d = k / depth, computed in double, stored as float (depth 0 -> inf, as numpy).
cv::Mat inverse_times(const cv::Mat& depth, double k) {
  cv::Mat d64;
  depth.convertTo(d64, CV_64F);
  cv::Mat out(depth.size(), CV_32FC1);
  for (int y = 0; y < d64.rows; ++y) {
    const double* s = d64.ptr<double>(y);
    float* o = out.ptr<float>(y);
    for (int x = 0; x < d64.cols; ++x) o[x] = static_cast<float>(k / s[x]);
  }
  return out;
}

cv::Mat decode_unchecked(const std::string& path, DispEncoding enc, const SampleFiles& f,
                         cv::Mat* valid_out) {
  cv::Mat disp, valid;
  switch (enc) {
    case DispEncoding::None:
      bad_file(path, "no disparity encoding given");
    case DispEncoding::Pfm: {
      disp = io::read_pfm(path);
      if (disp.channels() != 1) bad_file(path, "expected a 1-channel (Pf) PFM disparity map");
      if (f.sparse) {
        // The reference's StereoDataset when the reader gives no mask (ETH3D, Middlebury):
        // valid = disp < 1024, zero and negative values included; the evaluators' bounds come
        // on top. -inf is refused as well (it would make every mean infinite).
        valid = mask_where(disp, [](float d) { return std::isfinite(d) && d < 1024.0f; });
      } else {
        valid = mask_where(disp, [](float d) { return std::isfinite(d); });
      }
      break;
    }
    case DispEncoding::Png16Kitti:
      disp = io::read_disparity_png16(path, 256.0, &valid);
      break;
    case DispEncoding::Png16InStereo:
      disp = io::read_disparity_png16(path, 100.0, &valid);
      break;
    case DispEncoding::Png16CREStereo:
      // Dense: the reference's readDispCREStereo returns no mask.
      disp = io::read_disparity_png16(path, 32.0);
      valid = cv::Mat::ones(disp.size(), CV_32FC1);
      break;
    case DispEncoding::Png8:
      disp = io::read_disparity_png8(path, &valid);
      break;
    case DispEncoding::SintelRgb: {
      const cv::Mat raw = imread_or_throw(path, cv::IMREAD_UNCHANGED);
      if (raw.depth() != CV_8U || (raw.channels() != 3 && raw.channels() != 4)) {
        bad_file(path, "expected an 8-bit RGB PNG (Sintel disparity encoding)");
      }
      const int c = raw.channels();
      disp.create(raw.size(), CV_32FC1);
      for (int y = 0; y < raw.rows; ++y) {
        const std::uint8_t* p = raw.ptr<std::uint8_t>(y);
        float* d = disp.ptr<float>(y);
        for (int x = 0; x < raw.cols; ++x) {
          // OpenCV order is B, G, R. The reference computes R*4 in uint8 (wrapping for R >= 64,
          // i.e. d >= 256); here it is done in floating point, as Sintel's sintel_io.py does.
          const double b = p[x * c + 0], g = p[x * c + 1], r = p[x * c + 2];
          d[x] = static_cast<float>(r * 4.0 + g / 64.0 + b / 16384.0);
        }
      }
      valid = finite_positive(disp);
      if (!f.mask.empty()) {
        const cv::Mat occ = read_mask(f.mask);
        if (occ.size() != disp.size()) {
          bad_file(f.mask,
                   "occlusion mask is " + size_str(occ) + " but " + path + " is " + size_str(disp));
        }
        valid.setTo(0.0f, occ != 0.0f);
      }
      break;
    }
    case DispEncoding::VKitti2Depth: {
      const cv::Mat raw = read_u16_gray(path, "depth map (VKITTI2, cm)");
      disp.create(raw.size(), CV_32FC1);
      valid.create(raw.size(), CV_32FC1);
      const double k = 0.532725 * 725.0087;
      for (int y = 0; y < raw.rows; ++y) {
        const std::uint16_t* r = raw.ptr<std::uint16_t>(y);
        float* d = disp.ptr<float>(y);
        float* v = valid.ptr<float>(y);
        for (int x = 0; x < raw.cols; ++x) {
          const float depth = static_cast<float>(r[x] / 100.0);  // metres, float32 as numpy
          const bool ok = depth > 0.0f && depth < 655.0f;
          v[x] = ok ? 1.0f : 0.0f;
          d[x] = ok ? static_cast<float>(k / depth) : 0.0f;
        }
      }
      break;
    }
    case DispEncoding::FallingThingsDepth: {
      if (f.meta.empty())
        bad_file(path, "no _camera_settings.json given for the Falling Things depth");
      const double fx = falling_things_fx(f.meta);
      const cv::Mat raw = read_u16_gray(path, "depth map (Falling Things)");
      disp = inverse_times(raw, fx * 6.0 * 100.0);
      valid = finite_positive(disp);
      break;
    }
    case DispEncoding::TartanAirNpy: {
      const cv::Mat depth = read_npy(path);
      disp = inverse_times(depth, 80.0);
      valid = finite_positive(disp);
      break;
    }
    case DispEncoding::BoosterNpy:
      disp = to_float32(read_npy(path));
      valid = finite_positive(disp);
      break;
    case DispEncoding::Exr: {
      disp = to_float32(read_exr_first_channel(path));
      if (f.sparse) {
        valid = finite_positive(disp);
      } else {
        valid = mask_where(disp, [](float d) { return std::isfinite(d); });
      }
      break;
    }
    case DispEncoding::Depth: {
      if (!(f.depth_to_disp > 0)) bad_file(path, "no depth-to-disparity factor given");
      const std::string ext = lower_extension(path);
      cv::Mat depth;
      if (ext == ".png") {
        depth = read_u16_gray(path, "depth map");
      } else if (ext == ".npy") {
        depth = read_npy(path);
      } else if (ext == ".pfm") {
        depth = io::read_pfm(path);
        if (depth.channels() != 1) bad_file(path, "expected a 1-channel (Pf) PFM depth map");
      } else if (ext == ".exr") {
        depth = read_exr_first_channel(path);
      } else {
        bad_file(path, "unknown depth file type '" + ext +
                           "' (expected .png (16-bit), .npy, .pfm or .exr)");
      }
      // Depth 0 (no measurement) gives inf, negative depth a negative disparity: both invalid.
      disp = inverse_times(depth, f.depth_to_disp);
      if (f.depth_doffs != 0.0) disp -= f.depth_doffs;  // d = fx B / Z - (cx1 - cx0)
      valid = finite_positive(disp);
      break;
    }
    case DispEncoding::KenBurnsExr: {
      if (f.meta.empty()) bad_file(path, "no -meta.json given for the 3D Ken Burns depth");
      const double fov = kenburns_fov_degrees(f.meta);
      ensure_openexr_enabled();
      const cv::Mat raw = imread_or_throw(path, cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR);
      cv::Mat depth;
      if (raw.channels() == 1) {
        depth = raw;
      } else {
        cv::extractChannel(raw, depth, 0);  // the reference takes the first channel
      }
      // The reference's readDisp3DKenBurns: focal = 0.5 * 512 * tan(90deg - fov/2) (the images
      // are 512x512), baseline 40, disp = focal * baseline / depth.
      const double pi = std::acos(-1.0);
      const double focal = 0.5 * 512.0 * std::tan(pi / 2.0 - 0.5 * fov * pi / 180.0);
      disp = inverse_times(to_float32(depth), focal * 40.0);
      valid = finite_positive(disp);
      break;
    }
  }
  if (valid_out != nullptr) *valid_out = valid;
  return disp;
}

void check_size(const SampleFiles& f, const cv::Mat& ref, const std::string& ref_path,
                const cv::Mat& m, const std::string& path) {
  if (m.size() != ref.size()) {
    fail(dataset_of(f), "size mismatch: " + ref_path + " is " + size_str(ref) + " but " + path +
                            " is " + size_str(m));
  }
}

// The rectified rig of the sample's calibration file, read by the camera's parser
// (geometry/calib.h); where the file gives an image size it must be the images'.
geom::RectifiedIntrinsics sample_rig(const SampleFiles& f, const cv::Mat& left) {
  const std::string ds = dataset_of(f);
  const geom::RectifiedIntrinsics r = detail::load_rectified_rig(ds, f.calib);
  if (!r.size.empty() && r.size != left.size()) {
    fail(ds, f.calib + ": calibrated for " + std::to_string(r.size.width) + "x" +
                 std::to_string(r.size.height) + " images but " + f.left + " is " + size_str(left));
  }
  return r;
}

}  // namespace

// ---- .npy ------------------------------------------------------------------------------------

namespace {

// The value text of `key` in a numpy header dict ("{'descr': '<f4', 'fortran_order': False,
// 'shape': (480, 640), }"): a quoted string, a tuple in parentheses, or a bare word.
std::string header_value(const std::string& header, const std::string& key,
                         const std::string& path) {
  std::size_t p = std::string::npos;
  for (const char q : {'\'', '"'}) {
    p = header.find(std::string(1, q) + key + std::string(1, q));
    if (p != std::string::npos) {
      p += key.size() + 2;
      break;
    }
  }
  if (p == std::string::npos) bad_file(path, "malformed .npy header: no '" + key + "' key");
  while (p < header.size() && (header[p] == ' ')) ++p;
  if (p >= header.size() || header[p] != ':')
    bad_file(path, "malformed .npy header after '" + key + "'");
  ++p;
  while (p < header.size() && header[p] == ' ') ++p;
  if (p >= header.size()) bad_file(path, "malformed .npy header: no value for '" + key + "'");
  const char c = header[p];
  if (c == '\'' || c == '"') {
    const auto e = header.find(c, p + 1);
    if (e == std::string::npos) bad_file(path, "malformed .npy header: unterminated string");
    return header.substr(p + 1, e - p - 1);
  }
  if (c == '(') {
    const auto e = header.find(')', p);
    if (e == std::string::npos) bad_file(path, "malformed .npy header: unterminated shape");
    return header.substr(p, e - p + 1);
  }
  auto e = header.find_first_of(",}", p);
  if (e == std::string::npos) e = header.size();
  std::string v = header.substr(p, e - p);
  while (!v.empty() && v.back() == ' ') v.pop_back();
  return v;
}

std::vector<long long> parse_shape(const std::string& tuple, const std::string& path) {
  std::vector<long long> dims;
  std::size_t i = 1;  // after '('
  while (i < tuple.size()) {
    const char c = tuple[i];
    if (c == ' ' || c == ',' || c == ')') {
      ++i;
      continue;
    }
    if (c < '0' || c > '9') bad_file(path, "malformed .npy shape " + tuple);
    long long v = 0;
    while (i < tuple.size() && tuple[i] >= '0' && tuple[i] <= '9') {
      v = v * 10 + (tuple[i] - '0');
      if (v > io::kMaxElements) bad_file(path, ".npy shape " + tuple + " too large");
      ++i;
    }
    dims.push_back(v);
  }
  return dims;
}

}  // namespace

cv::Mat read_npy(const std::string& path) {
  try {
    if (!io::file_exists(path)) bad_file(path, "no such file");
    std::error_code ec;
    const auto file_size = std::filesystem::file_size(path, ec);
    if (ec) bad_file(path, "cannot get the file size: " + ec.message());
    const std::size_t max_bytes = std::size_t(1) << 33;
    if (file_size > max_bytes) bad_file(path, "file too large for a .npy disparity/depth map");
    const std::string bytes = io::read_file_bytes(path, max_bytes);
    if (bytes.size() < 10 || std::memcmp(bytes.data(), "\x93NUMPY", 6) != 0) {
      bad_file(path, "not a .npy file (bad magic)");
    }
    const int major = static_cast<unsigned char>(bytes[6]);
    std::size_t header_len = 0, offset = 0;
    const auto byte = [&](std::size_t i) {
      return static_cast<std::size_t>(static_cast<unsigned char>(bytes[i]));
    };
    if (major == 1) {
      header_len = byte(8) | (byte(9) << 8);
      offset = 10;
    } else if (major == 2 || major == 3) {
      if (bytes.size() < 12) bad_file(path, "truncated .npy header");
      header_len = byte(8) | (byte(9) << 8) | (byte(10) << 16) | (byte(11) << 24);
      offset = 12;
    } else {
      bad_file(path, "unsupported .npy format version " + std::to_string(major));
    }
    if (header_len > (1u << 20) || offset + header_len > bytes.size()) {
      bad_file(path, "truncated .npy header (header length " + std::to_string(header_len) +
                         ", file " + std::to_string(bytes.size()) + " bytes)");
    }
    const std::string header = bytes.substr(offset, header_len);
    offset += header_len;

    const std::string descr = header_value(header, "descr", path);
    int depth = -1;
    std::size_t item = 0;
    if (descr == "<f4" || descr == "=f4") {
      depth = CV_32F;
      item = 4;
    } else if (descr == "<f8" || descr == "=f8") {
      depth = CV_64F;
      item = 8;
    } else if (descr == ">f4" || descr == ">f8") {
      bad_file(path, "big-endian .npy data ('" + descr + "') is not supported");
    } else {
      bad_file(path, "unsupported .npy dtype '" + descr + "' (expected float32 or float64)");
    }
    const std::string fortran = header_value(header, "fortran_order", path);
    if (fortran == "True") bad_file(path, "Fortran-order .npy arrays are not supported");
    if (fortran != "False") bad_file(path, "malformed .npy header: fortran_order " + fortran);
    const std::string shape_text = header_value(header, "shape", path);
    if (shape_text.empty() || shape_text[0] != '(')
      bad_file(path, "malformed .npy shape " + shape_text);
    const std::vector<long long> dims = parse_shape(shape_text, path);
    if (!(dims.size() == 2 || (dims.size() == 3 && dims[2] == 1))) {
      bad_file(path, ".npy shape " + shape_text + " is not a 2-D map (H, W) or (H, W, 1)");
    }
    const long long h = dims[0], w = dims[1];
    if (h <= 0 || w <= 0 || h > io::kMaxDim || w > io::kMaxDim || h * w > io::kMaxElements) {
      bad_file(path, ".npy shape " + shape_text + " out of range");
    }
    const std::size_t need = static_cast<std::size_t>(h * w) * item;
    if (bytes.size() - offset < need) {
      bad_file(path, "truncated data: expected " + std::to_string(need) + " bytes, got " +
                         std::to_string(bytes.size() - offset));
    }
    cv::Mat out(static_cast<int>(h), static_cast<int>(w), CV_MAKETYPE(depth, 1));
    std::memcpy(out.data, bytes.data() + offset, need);  // little-endian host (x86/arm)
    return out;
  } catch (const io::FormatError& e) {
    throw DatasetError(e.what());
  }
}

void ensure_openexr_enabled() {
  static std::once_flag once;
  std::call_once(once, [] { setenv("OPENCV_IO_ENABLE_OPENEXR", "1", /*overwrite=*/0); });
}

cv::Mat decode_disparity(const std::string& path, DispEncoding encoding, const SampleFiles& files,
                         cv::Mat* valid) {
  try {
    return decode_unchecked(path, encoding, files, valid);
  } catch (const DatasetError& e) {
    fail(dataset_of(files), e.what());
  } catch (const io::FormatError& e) {
    fail(dataset_of(files), e.what());
  } catch (const cv::Exception& e) {
    fail(dataset_of(files), path + ": " + e.what());
  }
}

StereoSample load_sample(const SampleFiles& f) {
  StereoSample s;
  s.files = f;
  const std::string ds = dataset_of(f);
  try {
    s.left = io::read_image_rgb(f.left);
    s.right = io::read_image_rgb(f.right);
  } catch (const io::FormatError& e) {
    fail(ds, e.what());
  }
  check_size(f, s.left, f.left, s.right, f.right);
  if (!f.calib.empty()) s.rig = sample_rig(f, s.left);
  if (!f.disp.empty()) {
    if (f.encoding == DispEncoding::None) fail(ds, f.disp + ": no disparity encoding given");
    s.disp = decode_disparity(f.disp, f.encoding, f, &s.valid);
    check_size(f, s.left, f.left, s.disp, f.disp);
  }
  if (!f.disp_right.empty()) {
    cv::Mat unused;
    s.disp_right = decode_disparity(f.disp_right, f.encoding, f, &unused);
    check_size(f, s.left, f.left, s.disp_right, f.disp_right);
  }
  if (!f.mask.empty()) {
    try {
      s.mask = read_mask(f.mask);
    } catch (const io::FormatError& e) {
      fail(ds, e.what());
    }
    check_size(f, s.left, f.left, s.mask, f.mask);
    if (f.valid_nocc_only && !s.valid.empty()) s.valid.setTo(0.0f, s.mask != 255.0f);
    if (f.valid_mask_nonzero) {
      if (!s.valid.empty()) s.valid.setTo(0.0f, s.mask == 0.0f);
      s.mask = cv::Mat();  // a validity mask, not an evaluation region
    }
  }
  return s;
}

StereoSample StereoDataset::load(size_t i) const {
  if (i >= size()) {
    throw DatasetError(name() + ": sample index " + std::to_string(i) + " out of range (size " +
                       std::to_string(size()) + ")");
  }
  const SampleFiles& f = sample(i);
  if (f.dataset.empty()) {
    SampleFiles named = f;
    named.dataset = name();
    return load_sample(named);
  }
  return load_sample(f);
}

ListDataset::ListDataset(std::string name, bool sparse, std::vector<SampleFiles> samples)
    : name_(std::move(name)), sparse_(sparse), samples_(std::move(samples)) {
  for (SampleFiles& s : samples_) {
    s.dataset = name_;
    s.sparse = sparse_;
  }
}

}  // namespace defom::data
