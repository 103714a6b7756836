#include <algorithm>
#include <array>
#include <cmath>
#include <iomanip>
#include <map>
#include <sstream>

#include "pb4u/runner.hpp"

namespace pb4u {
namespace {

double median(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double percentile(std::vector<double> v, double q) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const double pos = q * static_cast<double>(v.size() - 1);
    const size_t lo = static_cast<size_t>(std::floor(pos)), hi = std::min(lo + 1, v.size() - 1);
    return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

std::string json_number(double v) {
    if (!std::isfinite(v)) return "null";
    std::ostringstream s;
    s << std::setprecision(10) << v;
    return s.str();
}

std::string json_string(const std::string& text) {
    std::string out = "\"";
    for (const char c : text) {
        if (c == '"' || c == '\\') out += '\\';
        out += c;
    }
    return out + "\"";
}

}  // namespace

std::string stats_json(const RunResult& r) {
    std::ostringstream j;
    j << "{\n";
    j << "  \"frames\": " << r.frames_done() << ",\n";
    j << "  \"vertices\": " << r.vertices << ",\n";
    j << "  \"triangles\": " << r.triangles << ",\n";
    j << "  \"K\": " << r.k << ",\n";
    j << "  \"ms_per_frame\": {\"median\": " << json_number(median(r.frame_ms)) << ", \"p90\": "
      << json_number(percentile(r.frame_ms, 0.9)) << "},\n";
    j << "  \"stage_ms\": {";
    bool first = true;
    for (const auto& [stage, v] : r.timing) {
        j << (first ? "" : ", ") << json_string(stage) << ": " << json_number(median(v));
        first = false;
    }
    j << "},\n  \"measured\": " << (r.measured ? "true" : "false") << ",\n  \"energy\": ";
    j << (r.measured ? "{" : "null");
    first = true;
    std::vector<double> totals(r.measured ? static_cast<size_t>(r.frames_done()) : 0, 0.0);
    for (const auto& [term, v] : r.energy) {
        double mean = 0;
        for (size_t i = 0; i < v.size(); ++i) {
            mean += v[i];
            if (i < totals.size()) totals[i] += v[i];
        }
        mean /= static_cast<double>(std::max<size_t>(v.size(), 1));
        j << (first ? "" : ", ") << json_string(term) << ": " << json_number(mean);
        first = false;
    }
    double total = 0;
    for (const double t : totals) total += t;
    if (r.measured) {
        j << (first ? "" : ", ") << "\"total\": "
          << json_number(total / static_cast<double>(std::max<size_t>(totals.size(), 1))) << "}";
    }
    j << ",\n";
    const auto max_of = [](const std::vector<double>& v) { return v.empty() ? 0.0 : *std::max_element(v.begin(), v.end()); };
    j << "  \"penetration_max\": " << (r.measured ? json_number(max_of(r.penetration)) : "null") << ",\n";
    j << "  \"stretch_max\": " << json_number(max_of(r.stretch)) << ",\n";
    j << "  \"nonfinite_frames\": 0,\n";
    const auto series = [&j](const char* name, const std::vector<double>& v) {
        j << "    " << json_string(name) << ": [";
        for (size_t i = 0; i < v.size(); ++i) j << (i ? ", " : "") << json_number(v[i]);
        j << "]";
    };
    j << "  \"per_frame\": {\n";
    series("energy_total", totals);
    j << ",\n";
    series("stretch", r.stretch);
    j << ",\n";
    series("penetration", r.penetration);
    j << "\n  },\n";
    j << "  \"effects\": [";
    for (size_t i = 0; i < r.effects.size(); ++i) j << (i ? ", " : "") << json_string(r.effects[i]);
    j << "],\n";
    j << "  \"interrupted\": " << (r.interrupted ? "true" : "false") << ",\n";
    if (r.refine > 0) j << "  \"refine\": " << r.refine << ",\n";
    if (r.vbd_iterations > 0) j << "  \"vbd_iterations\": " << r.vbd_iterations << ",\n";
    if (r.substeps > 1) j << "  \"substeps\": " << r.substeps << ",\n";
    if (!r.frame_substeps.empty()) {   // automatic substeps: frames that took each count
        std::map<int, int> count;
        for (const int n : r.frame_substeps) ++count[n];
        j << "  \"frame_substeps\": {";
        bool first_n = true;
        for (const auto& [n, frames] : count) {
            j << (first_n ? "" : ", ") << json_string(std::to_string(n)) << ": " << frames;
            first_n = false;
        }
        j << "},\n";
    }
    if (r.step_filter) {
        long corrections = 0;
        for (const int c : r.filter_corrections) corrections += c;
        j << "  \"step_filter_corrections\": " << corrections << ",\n";
    }
    if (r.extra_sweeps) {
        j << "  \"extra_sweep_solves\": " << r.extra_sweep_solves << ",\n";
        j << "  \"extra_sweep_solves_after_filter\": " << r.extra_sweep_filtered << ",\n";
    }
    if (!r.starts.empty()) {   // the refinement's start search: frames started at each point
        std::array<int, 3> count{};
        for (const BlockDescentStart s : r.starts) ++count[static_cast<size_t>(s)];
        j << "  \"refine_starts\": {";
        for (size_t k = 0; k < count.size(); ++k) {
            const char* name = k == 0 ? "network" : start_name(static_cast<BlockDescentStart>(k));
            j << (k ? ", " : "") << json_string(name) << ": " << count[k];
        }
        j << "},\n";
    }
    if (r.solver == "newton") {
        std::vector<double> it(r.newton_iterations.begin(), r.newton_iterations.end());
        j << "  \"newton_iterations\": {\"median\": " << json_number(median(it)) << ", \"max\": "
          << json_number(it.empty() ? 0.0 : *std::max_element(it.begin(), it.end())) << ", \"unconverged_frames\": "
          << r.newton_unconverged << "},\n";
    }
    j << "  \"solver\": " << json_string(r.solver) << "\n}\n";
    return j.str();
}

}  // namespace pb4u
