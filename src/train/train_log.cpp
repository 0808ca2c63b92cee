#include "train/train_log.h"

#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

namespace defom::train {

namespace fs = std::filesystem;

TrainLog::TrainLog(const TrainConfig& train, bool main, std::ostream& log, int64_t start_step)
    : main_(main),
      log_(log),
      means_(train.log_freq),
      progress_(train.num_steps, "step", start_step, train.batch_size) {
  if (!main_) return;
  const std::string dir = (fs::path(train.log_dir) / train.name).string();
  fs::create_directories(dir);
  events_ = std::make_unique<util::EventWriter>(dir);
  jsonl_ = std::make_unique<util::JsonlLog>((fs::path(dir) / "train.jsonl").string());
}

void TrainLog::step(int64_t step, int64_t end, const StepStats& stats, double lr, int64_t skipped) {
  const std::map<std::string, double> scalars = {
      {"loss", stats.loss},       {"epe", stats.metrics.epe}, {"1px", stats.metrics.px1},
      {"3px", stats.metrics.px3}, {"5px", stats.metrics.px5}, {"grad_norm", stats.grad_norm}};
  const bool full = means_.push(scalars);
  if (!main_ || !(full || step == end)) return;
  auto m = means_.take();
  m["lr"] = lr;
  log_ << progress_.line(step, m) << "\n" << std::flush;
  nlohmann::json rec = {{"step", step}, {"lr", lr}, {"skipped", skipped}};
  for (const auto& [k, v] : m) {
    rec[k] = v;
    events_->add_scalar("train/" + k, v, step);
  }
  events_->flush();
  jsonl_->write(rec);
}

void TrainLog::validation(int64_t step, const eval::DatasetSummary& summary, double seconds) {
  if (!main_) return;
  jsonl_->write({{"step", step}, {"validation", summary.to_json()}, {"validation_s", seconds}});
  if (summary.epe) events_->add_scalar("val/epe", *summary.epe, step);
  if (summary.bad) events_->add_scalar("val/bad", 100.0 * *summary.bad, step);
  events_->flush();
}

}  // namespace defom::train
