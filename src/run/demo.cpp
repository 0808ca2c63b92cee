#include "run/demo.h"

#include <iomanip>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "io/formats.h"

namespace defom::run {

RealPair load_real_pair(const std::string& left, const std::string& right, const std::string& gt8,
                        double scale) {
  RealPair p;
  p.name = left;
  auto l = io::read_image_rgb(left), r = io::read_image_rgb(right);
  auto g = io::read_disparity_png8(gt8);
  if (l.size() != r.size() || l.size() != g.size()) {
    throw std::invalid_argument(left + ": left, right and ground truth differ in size");
  }
  cv::resize(l, p.left, cv::Size(), scale, scale, cv::INTER_AREA);
  cv::resize(r, p.right, cv::Size(), scale, scale, cv::INTER_AREA);
  cv::resize(g, p.gt, p.left.size(), 0, 0, cv::INTER_NEAREST);
  p.gt *= scale;
  return p;
}

eval::Protocol real_pair_protocol(const std::string& display_name) {
  eval::Protocol p = eval::middlebury_protocol('Q');
  p.name = "real_pair";
  p.display_name = display_name;
  p.gt_less_than.reset();
  p.gt_greater_than = 0.0;
  return p;
}

cv::Mat sgbm_disparity(const RealPair& pair, int num_disparities) {
  cv::Mat l8, r8, lg, rg;
  pair.left.convertTo(l8, CV_8UC3);
  pair.right.convertTo(r8, CV_8UC3);
  cv::cvtColor(l8, lg, cv::COLOR_RGB2GRAY);
  cv::cvtColor(r8, rg, cv::COLOR_RGB2GRAY);
  const int nd = ((num_disparities + 15) / 16) * 16;
  const int block = 5;
  auto sgbm = cv::StereoSGBM::create(0, nd, block, 8 * block * block, 32 * block * block, 1, 63, 10,
                                     100, 32, cv::StereoSGBM::MODE_SGBM);
  cv::Mat d16, d;
  sgbm->compute(lg, rg, d16);
  d16.convertTo(d, CV_32F, 1.0 / 16.0);
  d.setTo(0, d < 0);  // invalid matches
  return d;
}

std::string demo_table(const std::vector<DemoRow>& rows, const std::string& real_name) {
  std::ostringstream o;
  o << std::fixed;
  o << "| method | synthetic EPE | Bad1 % | Bad2 % | Bad3 % | " << real_name
    << " EPE | Bad1 % | Bad2 % | Bad3 % |\n";
  o << "|---|---|---|---|---|---|---|---|---|\n";
  auto cells = [&](const std::optional<eval::MetricValues>& v) {
    if (!v) {
      o << " n/a | n/a | n/a | n/a |";
      return;
    }
    o << " " << std::setprecision(3) << v->epe << " |" << std::setprecision(2);
    for (const double t : {1.0, 2.0, 3.0}) {
      const auto b = v->bad_at(t);  // the default thresholds hold 1, 2 and 3
      if (b)
        o << " " << 100 * *b << " |";
      else
        o << " n/a |";
    }
  };
  for (const auto& r : rows) {
    o << "| " << r.name << " |";
    std::optional<eval::MetricValues> synth;
    if (r.synthetic) {
      // EPE as the protocol reports it (mean of per-image EPE); rates pooled as "things" does.
      eval::MetricValues v;
      v.epe = r.synthetic->epe.value_or(0);
      if (r.synthetic->all.pooled) {
        v.bad_thresholds = r.synthetic->all.pooled->bad_thresholds;
        v.bad = r.synthetic->all.pooled->bad;
      }
      synth = v;
    }
    cells(synth);
    cells(r.real.all.values);
    o << "\n";
  }
  return o.str();
}

}  // namespace defom::run
