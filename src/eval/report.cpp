// SPDX-License-Identifier: MIT
#include "eval/report.h"

#include <cstdio>
#include <sstream>

#include "core/labels.h"

namespace p3d::eval {

nlohmann::json summary_json(const PanopticSummary& s) {
  return {{"prq", 100 * s.prq},
          {"rsq", 100 * s.rsq},
          {"rrq", 100 * s.rrq},
          {"prq_things", 100 * s.prq_things},
          {"rsq_things", 100 * s.rsq_things},
          {"rrq_things", 100 * s.rrq_things},
          {"prq_stuff", 100 * s.prq_stuff},
          {"rsq_stuff", 100 * s.rsq_stuff},
          {"rrq_stuff", 100 * s.rrq_stuff},
          {"num_classes", s.num_classes}};
}

namespace {

bool reported(const ClassStats& c) { return c.num_gt > 0 || c.tp + c.fp + c.fn > 0; }

nlohmann::json per_class_json(const PanopticStats& stats, const PanopticQualityOptions& o) {
  nlohmann::json j = nlohmann::json::object();
  for (int c = 0; c < kNumClasses; ++c) {
    const ClassStats& cs = stats.per_class[c];
    if (o.ignored(c) || !reported(cs)) continue;
    j[std::to_string(c)] = {{"name", class_name(c)}, {"prq", 100 * cs.prq()}, {"rsq", 100 * cs.rsq()},
                            {"rrq", 100 * cs.rrq()}, {"tp", cs.tp},           {"fp", cs.fp},
                            {"fn", cs.fn},           {"num_gt", cs.num_gt}};
  }
  return j;
}

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f", 100 * v);
  return buf;
}

// Classes shown in the per-class tables: every class not ignored.
std::vector<int> table_classes(const PanopticQualityOptions& o) {
  std::vector<int> cs;
  for (int c = 1; c < kNumClasses; ++c)
    if (!o.ignored(c)) cs.push_back(c);
  return cs;
}

std::string cell(const ClassStats& cs, double v) { return cs.num_gt > 0 ? fmt(v) : "-"; }

}  // namespace

namespace {
nlohmann::json surface_json(const SurfaceCounts& g) {
  return {{"precision", 100 * g.precision()}, {"recall", 100 * g.recall()}, {"f1", 100 * g.f1()},
          {"gt_voxels", g.gt},           {"pred_voxels", g.pred}};
}
// "P / R / F1" in percent.
std::string surface_text(const SurfaceCounts& g) {
  char buf[96];
  std::snprintf(buf, sizeof(buf), "precision %.2f, recall %.2f, F1 %.2f", 100 * g.precision(), 100 * g.recall(),
                100 * g.f1());
  return buf;
}
}  // namespace

nlohmann::json geometry_json(const GeometryCounts& g) {
  nlohmann::json j = surface_json(g);
  if (g.split) {
    j["observed"] = surface_json(g.observed);
    j["occluded"] = surface_json(g.occluded());
  }
  if (g.by_depth) {
    nlohmann::json v;
    std::vector<int> edges;
    for (int b = 0; b <= VisibleByDepth::kBins; ++b) edges.push_back(b);
    v["bin_edges_m"] = edges;  // the last bin also takes everything beyond its lower edge
    for (int k = 0; k < VisibleByDepth::kGroups; ++k) {
      nlohmann::json recall = nlohmann::json::array();
      for (int b = 0; b < VisibleByDepth::kBins; ++b)
        recall.push_back(g.visible.gt[k][b] > 0 ? nlohmann::json(100.0 * g.visible.covered[k][b] / g.visible.gt[k][b])
                                                : nlohmann::json());
      v[kSurfaceKindNames[k]] = {{"gt_voxels", g.visible.gt[k]}, {"covered", g.visible.covered[k]}, {"recall", recall}};
    }
    j["visible_by_depth"] = v;
  }
  return j;
}

std::string geometry_text(const GeometryCounts& g, int64_t dilation) {
  std::string t = "Geometry (class-agnostic surface voxels within " + std::to_string(dilation) +
                  " voxel(s) of the other side; not part of PRQ): " + surface_text(g) + " (" + std::to_string(g.pred) +
                  " predicted, " + std::to_string(g.gt) + " ground-truth voxels)";
  if (g.split)
    t += "; observed region: " + surface_text(g.observed) + "; occluded: " + surface_text(g.occluded());
  return t;
}

std::string visible_by_depth_text(const GeometryCounts& g) {
  std::string t;
  if (g.by_depth) {
    // Recall of the visible ground-truth surface by camera depth, one row per group.
    t += "Visible surface recall by camera depth (% of the ground-truth voxels; voxels in parentheses):\n";
    char buf[64];
    t += "depth (m)";
    for (int b = 0; b < VisibleByDepth::kBins; ++b) {
      std::snprintf(buf, sizeof(buf), b + 1 < VisibleByDepth::kBins ? " %13d-%d" : " %14d+", b, b + 1);
      t += buf;
    }
    for (int k = 0; k < VisibleByDepth::kGroups; ++k) {
      std::snprintf(buf, sizeof(buf), "\n%-9s", kSurfaceKindNames[k]);
      t += buf;
      for (int b = 0; b < VisibleByDepth::kBins; ++b) {
        const int64_t n = g.visible.gt[k][b];
        if (n == 0)
          std::snprintf(buf, sizeof(buf), " %15s", "-");
        else
          std::snprintf(buf, sizeof(buf), " %6.1f (%6lld)", 100.0 * g.visible.covered[k][b] / n, static_cast<long long>(n));
        t += buf;
      }
    }
    t += "\n";
  }
  return t;
}

nlohmann::json results_json(const PanopticAccumulator& acc) {
  const PanopticQualityOptions& o = acc.options();
  nlohmann::json j = summary_json(acc.summary());
  j["per_class"] = per_class_json(acc.totals(), o);
  j["num_images"] = acc.images().size();
  nlohmann::json missing = nlohmann::json::array(), images = nlohmann::json::array();
  for (const ImageResult& r : acc.images()) {
    if (r.missing_prediction) missing.push_back(r.name);
    nlohmann::json im = summary_json(summarize(r.stats, o));
    im["name"] = r.name;
    im["missing_prediction"] = r.missing_prediction;
    im["num_gt_segments"] = r.num_gt_segments;
    im["num_pred_segments"] = r.num_pred_segments;
    im["per_class"] = per_class_json(r.stats, o);
    im["geometry"] = geometry_json(r.geometry);
    images.push_back(im);
  }
  j["missing_predictions"] = missing;
  j["per_image"] = images;
  j["options"] = {{"surface_threshold", o.surface_threshold()},
                  {"dilation", o.dilation()},
                  {"reference_dilation", o.reference_dilation()},
                  {"iou_threshold", o.iou_threshold()},
                  {"ignored_classes", o.ignored_classes()}};
  j["geometry"] = geometry_json(acc.geometry_totals());
  return j;
}

std::string results_text(const PanopticAccumulator& acc) {
  const PanopticSummary s = acc.summary();
  std::ostringstream os;
  char line[256];
  os << "Panoptic reconstruction quality over " << acc.images().size() << " images (percent)\n";
  std::snprintf(line, sizeof(line), "%-8s %7s %7s %7s | %7s %7s %7s | %7s %7s %7s\n", "", "PRQ", "RSQ", "RRQ", "PRQ",
                "RSQ", "RRQ", "PRQ", "RSQ", "RRQ");
  os << line;
  std::snprintf(line, sizeof(line), "%-8s %7s %7s %7s | %23s | %23s\n", "", "", "all", "", "things", "stuff");
  os << line;
  std::snprintf(line, sizeof(line), "%-8s %7s %7s %7s | %7s %7s %7s | %7s %7s %7s\n", "result", fmt(s.prq).c_str(),
                fmt(s.rsq).c_str(), fmt(s.rrq).c_str(), fmt(s.prq_things).c_str(), fmt(s.rsq_things).c_str(),
                fmt(s.rrq_things).c_str(), fmt(s.prq_stuff).c_str(), fmt(s.rsq_stuff).c_str(),
                fmt(s.rrq_stuff).c_str());
  os << line << "\nPer class\n";
  const std::vector<int> classes = table_classes(acc.options());
  std::snprintf(line, sizeof(line), "%-6s", "");
  os << line;
  for (int c : classes) {
    std::snprintf(line, sizeof(line), " %8.8s", class_name(c));
    os << line;
  }
  os << "\n";
  const char* names[3] = {"PRQ", "RSQ", "RRQ"};
  for (int m = 0; m < 3; ++m) {
    std::snprintf(line, sizeof(line), "%-6s", names[m]);
    os << line;
    for (int c : classes) {
      const ClassStats& cs = acc.totals().per_class[c];
      const double v = m == 0 ? cs.prq() : m == 1 ? cs.rsq() : cs.rrq();
      std::snprintf(line, sizeof(line), " %8s", cell(cs, v).c_str());
      os << line;
    }
    os << "\n";
  }
  for (const char* what : {"TP", "FP", "FN"}) {
    std::snprintf(line, sizeof(line), "%-6s", what);
    os << line;
    for (int c : classes) {
      const ClassStats& cs = acc.totals().per_class[c];
      const int64_t v = what[1] == 'P' ? (what[0] == 'T' ? cs.tp : cs.fp) : cs.fn;
      std::snprintf(line, sizeof(line), " %8lld", static_cast<long long>(v));
      os << line;
    }
    os << "\n";
  }
  os << "\n" << geometry_text(acc.geometry_totals(), acc.options().dilation()) << "\n"
     << visible_by_depth_text(acc.geometry_totals());
  int missing = 0;
  for (const ImageResult& r : acc.images()) missing += r.missing_prediction;
  if (missing > 0) os << missing << " image(s) had no prediction file and were evaluated as empty predictions\n";
  return os.str();
}

std::string results_markdown(const PanopticAccumulator& acc) {
  const PanopticSummary s = acc.summary();
  std::ostringstream os;
  os << "# Panoptic reconstruction quality\n\n" << acc.images().size() << " images, values in percent.\n\n";
  os << "| | PRQ | RSQ | RRQ | PRQ things | RSQ things | RRQ things | PRQ stuff | RSQ stuff | RRQ stuff |\n";
  os << "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
  os << "| result | " << fmt(s.prq) << " | " << fmt(s.rsq) << " | " << fmt(s.rrq) << " | " << fmt(s.prq_things) << " | "
     << fmt(s.rsq_things) << " | " << fmt(s.rrq_things) << " | " << fmt(s.prq_stuff) << " | " << fmt(s.rsq_stuff)
     << " | " << fmt(s.rrq_stuff) << " |\n\n";
  os << geometry_text(acc.geometry_totals(), acc.options().dilation()) << ".\n\n## Per class\n\n|";
  const std::vector<int> classes = table_classes(acc.options());
  for (int c : classes) os << " | " << class_name(c);
  os << " |\n| ---";
  for (size_t i = 0; i < classes.size(); ++i) os << " | ---:";
  os << " |\n";
  const char* names[3] = {"PRQ", "RSQ", "RRQ"};
  for (int m = 0; m < 3; ++m) {
    os << "| " << names[m];
    for (int c : classes) {
      const ClassStats& cs = acc.totals().per_class[c];
      os << " | " << cell(cs, m == 0 ? cs.prq() : m == 1 ? cs.rsq() : cs.rrq());
    }
    os << " |\n";
  }
  os << "| TP / FP / FN";
  for (int c : classes) {
    const ClassStats& cs = acc.totals().per_class[c];
    os << " | " << cs.tp << " / " << cs.fp << " / " << cs.fn;
  }
  os << " |\n\n## Per image\n\n| image | PRQ | RSQ | RRQ | GT segments | predicted segments | note |\n"
     << "| --- | ---: | ---: | ---: | ---: | ---: | --- |\n";
  for (const ImageResult& r : acc.images()) {
    const PanopticSummary is = summarize(r.stats, acc.options());
    os << "| " << r.name << " | " << fmt(is.prq) << " | " << fmt(is.rsq) << " | " << fmt(is.rrq) << " | "
       << r.num_gt_segments << " | " << r.num_pred_segments << " | "
       << (r.missing_prediction ? "no prediction file" : "") << " |\n";
  }
  return os.str();
}

}  // namespace p3d::eval
