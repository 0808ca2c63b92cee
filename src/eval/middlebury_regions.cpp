// Middlebury "in detail" regions: occluded / non-occluded from mask0nocc.png, and textureless.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "eval/metrics.h"
#include "eval/metrics_internal.h"
#include "io/formats.h"

namespace defom::eval {

using detail::printf_string;

namespace {

// Bilinear upsampling by an integer factor with align_corners=True (PyTorch's
// F.interpolate(..., scale_factor=s, mode='bilinear', align_corners=True)).
cv::Mat upsample_align_corners(const cv::Mat& src, int s) {
  const int h = src.rows, w = src.cols, H = h * s, W = w * s;
  struct Tap {
    int i0, i1;
    float l1;
  };
  auto axis = [](int in, int out) {
    std::vector<Tap> taps(static_cast<std::size_t>(out));
    const float scale = out > 1 ? static_cast<float>(in - 1) / static_cast<float>(out - 1) : 0.f;
    for (int o = 0; o < out; ++o) {
      const float pos = scale * static_cast<float>(o);
      const int i0 = std::min(static_cast<int>(pos), in - 1);
      const int i1 = std::min(i0 + 1, in - 1);
      taps[static_cast<std::size_t>(o)] = {i0, i1, pos - static_cast<float>(i0)};
    }
    return taps;
  };
  const std::vector<Tap> ty = axis(h, H), tx = axis(w, W);
  cv::Mat dst(H, W, CV_32F);
  for (int y = 0; y < H; ++y) {
    const Tap& a = ty[static_cast<std::size_t>(y)];
    const float* r0 = src.ptr<float>(a.i0);
    const float* r1 = src.ptr<float>(a.i1);
    const float l0y = 1.f - a.l1;
    float* d = dst.ptr<float>(y);
    for (int x = 0; x < W; ++x) {
      const Tap& b = tx[static_cast<std::size_t>(x)];
      const float l0x = 1.f - b.l1;
      d[x] = l0y * (l0x * r0[b.i0] + b.l1 * r0[b.i1]) + a.l1 * (l0x * r1[b.i0] + b.l1 * r1[b.i1]);
    }
  }
  return dst;
}

// Mean over s×s blocks with stride s (F.avg_pool2d(x, s, s)); output floor(H/s)×floor(W/s).
cv::Mat avg_pool(const cv::Mat& src, int s) {
  if (s == 1) return src;
  const int h = src.rows / s, w = src.cols / s;
  cv::Mat dst(h, w, CV_32F, cv::Scalar(0));
  const float inv = 1.f / static_cast<float>(s * s);
  for (int y = 0; y < h; ++y) {
    float* d = dst.ptr<float>(y);
    for (int dy = 0; dy < s; ++dy) {
      const float* r = src.ptr<float>(y * s + dy);
      for (int x = 0; x < w; ++x) {
        float acc = 0.f;
        for (int dx = 0; dx < s; ++dx) acc += r[x * s + dx];
        d[x] += acc;
      }
    }
    for (int x = 0; x < w; ++x) d[x] *= inv;
  }
  return dst;
}

}  // namespace

// ---- Middlebury "in detail" --------------------------------------------------------------

MiddleburyRegions middlebury_regions(const cv::Mat& nocc_mask) {
  if (nocc_mask.empty() || nocc_mask.dims != 2) {
    throw std::invalid_argument("middlebury_regions: empty mask");
  }
  cv::Mat m = nocc_mask;
  if (m.channels() == 3 || m.channels() == 4) {
    if (m.depth() != CV_8U) throw std::invalid_argument("middlebury_regions: unsupported mask");
    cv::cvtColor(m, m, m.channels() == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
  }
  if (m.channels() != 1 || (m.depth() != CV_8U && m.depth() != CV_32F)) {
    throw std::invalid_argument("middlebury_regions: expected a CV_8UC1 or CV_32FC1 mask");
  }
  MiddleburyRegions r;
  cv::compare(m, 128, r.occ, cv::CMP_EQ);
  cv::compare(m, 255, r.noc, cv::CMP_EQ);
  return r;
}

MiddleburyRegions read_middlebury_regions(const std::string& mask0nocc_png) {
  return middlebury_regions(io::read_disparity_png8(mask0nocc_png));
}

cv::Mat textureless_mask(const cv::Mat& image, char res, double base_threshold) {
  int s = 1;
  double threshold = base_threshold;
  if (res == 'H') {
    s = 2;
    threshold += 0.02;
  } else if (res == 'Q') {
    s = 4;
    threshold += 0.03;
  } else if (res != 'F') {
    throw std::invalid_argument(
        std::string("textureless_mask: resolution must be F, H or Q, got '") + res + "'");
  }
  if (image.empty() || image.dims != 2)
    throw std::invalid_argument("textureless_mask: empty image");
  const int nch = image.channels();
  if (nch != 1 && nch != 3) {
    throw std::invalid_argument("textureless_mask: expected a 1- or 3-channel image");
  }
  cv::Mat f;
  image.convertTo(f, CV_32F);
  std::vector<cv::Mat> ch;
  cv::split(f, ch);
  for (cv::Mat& c : ch) {
    if (s > 1) c = upsample_align_corners(c, s);
  }
  double maxv = -std::numeric_limits<double>::infinity();
  for (const cv::Mat& c : ch) {
    double mn = 0, mx = 0;
    cv::minMaxLoc(c, &mn, &mx);
    maxv = std::max(maxv, mx);
  }
  if (maxv > 1.0) {
    for (cv::Mat& c : ch) c *= static_cast<float>(1.0 / maxv);
  }

  const float c1 = 0.01f * 0.01f, c2 = 0.03f * 0.03f;
  const cv::Size win(33, 33);
  auto box = [&](const cv::Mat& z) {
    cv::Mat out;
    cv::boxFilter(z, out, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    return out;
  };
  cv::Mat mask(image.rows, image.cols, CV_8UC1, cv::Scalar(255));
  for (const cv::Mat& x : ch) {
    const int H = x.rows, W = x.cols;
    const cv::Mat mu_x = box(x);
    const cv::Mat sigma_x = box(x.mul(x)) - mu_x.mul(mu_x);
    cv::Mat padded;
    cv::copyMakeBorder(x, padded, 1, 1, 1, 1, cv::BORDER_REPLICATE);
    // y(i,j) = x(i-1,j), x(i+1,j), x(i,j-1), x(i,j+1): the reference's y[..., 0:h-2, 1:w-1],
    // y[..., 2:h, 1:w-1], y[..., 1:h-1, 0:w-2], y[..., 1:h-1, 2:w] of the padded image.
    const cv::Rect shifts[4] = {cv::Rect(1, 0, W, H), cv::Rect(1, 2, W, H), cv::Rect(0, 1, W, H),
                                cv::Rect(2, 1, W, H)};
    for (const cv::Rect& roi : shifts) {
      const cv::Mat y = padded(roi).clone();
      const cv::Mat mu_y = box(y);
      const cv::Mat sigma_y = box(y.mul(y)) - mu_y.mul(mu_y);
      const cv::Mat sigma_xy = box(x.mul(y)) - mu_x.mul(mu_y);
      const cv::Mat num = (2.f * mu_x.mul(mu_y) + c1).mul(2.f * sigma_xy + c2);
      const cv::Mat den = (mu_x.mul(mu_x) + mu_y.mul(mu_y) + c1).mul(sigma_x + sigma_y + c2);
      const cv::Mat ssim = avg_pool(num / den, s);
      cv::Mat above;
      cv::compare(ssim, threshold, above, cv::CMP_GT);
      // The pooled map is floor(s*h/s) = h rows; guard anyway.
      mask &= above(cv::Rect(0, 0, image.cols, image.rows));
    }
  }
  return mask;
}

std::vector<NamedMask> middlebury_detail_regions(const cv::Mat& nocc_mask,
                                                 const cv::Mat& left_image, char res) {
  const MiddleburyRegions r = middlebury_regions(nocc_mask);
  return {{"occ", r.occ}, {"noc", r.noc}, {"textureless", textureless_mask(left_image, res)}};
}

}  // namespace defom::eval
