// Readers and writers for the image and ground-truth formats of the stereo datasets
// (../shared/REFERENCE.md, "Ground-truth formats"). Torch-free: OpenCV only.
//
// All images and maps are cv::Mat with rows top-to-bottom. Every failure throws
// defom::io::FormatError whose message starts with the file name and says what is wrong,
// e.g. "aloe.pfm: truncated data: expected 1228800 bytes of float32, got 1000".
// Readers never trust sizes from a header: width and height are each capped at kMaxDim and
// width*height*channels at kMaxElements, and the bytes available are checked before any
// allocation. Only regular files are read (no FIFOs or devices, so nothing can hang).
// Every writer is atomic (util/atomic_file.h): the final file appears complete or not at all.
//
// Notes on the data sets:
//  - Middlebury 2005/2006 8-bit PNG ground truth holds the disparity itself (0 = unknown).
//    Checked on the Aloe pair shipped by Debian's opencv-doc
//    (/usr/share/doc/opencv-doc/examples/data/aloe{L,R}.jpg, aloeGT.png): aloeGT.png is an
//    8-bit, 1-channel (grayscale) PNG of 1282x1110, the same size as aloeL.jpg/aloeR.jpg
//    (i.e. the full-size Middlebury 2006 Aloe), values 0..211 with 170 distinct levels and
//    49130 zero (unknown) pixels (3.5%). The values are the full-size disparity in pixels,
//    unscaled: warping the right image with x_r = x - f*GT gives a mean absolute gray
//    difference of 7.8 for f = 1 against 15-17 for f = 0.95/1.05 and >= 30 for f = 0.5, 2, 3
//    or 1/3. So read_disparity_png8(aloeGT.png) is directly the disparity of aloeL.jpg.
//    (Middlebury's half/third-size versions are different files whose values are scaled
//    down with the images; they are not what opencv-doc ships.)
//  - KITTI: 16-bit PNG / 256; InStereo2K: / 100; CREStereo: / 32; 0 = invalid.
#pragma once

#include <cstddef>
#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>

namespace defom::io {

// The one exception type of this module. what() always names the file and the problem.
class FormatError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Limits applied to every header before allocating.
constexpr long long kMaxDim = 65536;                 // width and height each
constexpr long long kMaxElements = (1LL << 31) / 4;  // width * height * channels
constexpr std::size_t kMaxPfmHeaderBytes = 65536;    // header incl. comments

// ---- small helpers -------------------------------------------------------------------------

// True when `path` names an existing regular file (following symlinks).
bool file_exists(const std::string& path);

// Whole file as bytes. FormatError when missing, not a regular file, unreadable, or larger
// than `max_bytes`.
std::string read_file_bytes(const std::string& path, std::size_t max_bytes = std::size_t(1) << 32);

// ---- PFM -----------------------------------------------------------------------------------
// Header: magic `Pf` (1 channel) or `PF` (3 channels), width, height, scale, as tokens separated
// by any whitespace (`#` comment lines are tolerated between tokens, as in netpbm); exactly one
// whitespace byte (or "\r\n") ends the header. Negative scale = little-endian data, positive =
// big-endian; |scale| is ignored. Rows are stored bottom-to-top. Values (inf = invalid, NaN)
// are copied bit-exactly. Trailing bytes after the data are ignored.

// CV_32FC1 for `Pf`, CV_32FC3 for `PF` (channel order as stored, i.e. RGB).
cv::Mat read_pfm(const std::string& path);
// The same from memory; `name` is used in error messages.
cv::Mat decode_pfm(const std::string& bytes, const std::string& name);
// The PFM file bytes of `m` (CV_32FC1 -> Pf, CV_32FC3 -> PF), scale -1.0 for little endian,
// 1.0 for big endian.
std::string encode_pfm(const cv::Mat& m, bool little_endian = true,
                       const std::string& name = "<pfm>");
// Atomic write of encode_pfm(m, little_endian).
void write_pfm(const std::string& path, const cv::Mat& m, bool little_endian = true);

// ---- 16-bit PNG disparity (KITTI / 256, InStereo2K / 100, CREStereo / 32) -------------------

// CV_32FC1 = value / divisor. If `valid` is given it receives CV_32FC1 of 1 where value > 0,
// else 0 (invalid pixels hold 0 in the result). Refuses anything but 16-bit single-channel.
cv::Mat read_disparity_png16(const std::string& path, double divisor, cv::Mat* valid = nullptr);
// Writes round(d * scale) clamped to [0, 65535] as a 16-bit gray PNG; negative, NaN and inf
// become 0 (= invalid). `disp` must be single-channel CV_32F or CV_64F. Atomic.
void write_disparity_png16(const std::string& path, const cv::Mat& disp, double scale = 256.0);

// ---- 8-bit PNG disparity (Middlebury 2005/2006) -------------------------------------------

// CV_32FC1 holding the 8-bit value itself (the disparity, see the note above), 0 = invalid;
// `valid` as for read_disparity_png16. Accepts 1-channel images, and 3/4-channel ones whose
// color channels are all equal (gray saved as RGB; alpha ignored).
cv::Mat read_disparity_png8(const std::string& path, cv::Mat* valid = nullptr);

// ---- images --------------------------------------------------------------------------------

// cv::imread(path, flags) behind the checks every reader here applies: a regular, non-empty file
// starting with a PNG, JPEG or OpenEXR signature (OpenCV would otherwise also sniff for formats
// such as DICOM whose decoders abort the process on malformed input), and
// PNG header sizes within the limits and the file size. Never returns an empty Mat: FormatError
// naming the file instead (cv::Exception is converted). For readers elsewhere that need imread.
cv::Mat imread_safe(const std::string& path, int flags);

// CV_32FC3 in RGB order with values 0..255: 8-bit sources as is, 16-bit sources divided by 257
// (65535 -> 255, not rounded). Gray is replicated to 3 channels, alpha dropped. Files are
// decoded without applying EXIF orientation (as PIL's Image.open does in the reference).
cv::Mat read_image_rgb(const std::string& path);

// Writes `img` as PNG exactly like cv::imwrite would (OpenCV channel order: 1 = gray,
// 3 = BGR, 4 = BGRA; depth CV_8U or CV_16U), whatever the extension of `path`. Atomic.
void write_png(const std::string& path, const cv::Mat& img);
// The inverse of read_image_rgb: CV_32FC3/CV_8UC3 RGB (or 1-channel gray) 0..255, rounded and
// saturated to 8 bits, written as PNG. Atomic.
void write_image_rgb(const std::string& path, const cv::Mat& rgb);

}  // namespace defom::io
