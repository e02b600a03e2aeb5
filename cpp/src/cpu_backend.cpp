// CPU backend: the same host-device operators as the CUDA backend, looped on the host and
// parallel over candidates (OpenMP when available).

#include <algorithm>
#include <cmath>
#include <numeric>
#include <sstream>

#include "egoga/backend.hpp"
#include "egoga/cost.hpp"
#include "egoga/errors.hpp"
#include "egoga/ga_ops.hpp"
#include "ga_host.hpp"

namespace egoga {

StepResult Backend::process(const StepRequest& q) {
  StepResult r;
  if (q.uploaded) {
    r.stats = slot_stats_[q.slot];
  } else {
    r.stats = load_frame(q.image, q.slot);
  }
  if (q.ref_slot >= 0) {
    r.textureless = textureless_pair(r.stats.stddev, q.ref_std, q.min_texture_std);
    if (!r.textureless) {
      r.search = search(q.ref_slot, q.slot, q.prior, q.frame, q.control);
      r.searched = true;
    }
  }
  if (q.next != nullptr) load_frame(*q.next, q.next_slot);
  return r;
}

FrameStats resample_bev(const BevMap& map, const ImageView& image, float* out) {
  check_frame(image, map);
  const int n = map.grid.rows * map.grid.cols;
  StatsAccum total;
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp parallel
#endif
  {
    StatsAccum local;
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp for schedule(static)
#endif
    for (int i = 0; i < n; ++i) {
      if (!map.valid[i]) {
        if (out != nullptr) out[i] = 0.0f;
        continue;
      }
      const float v = bev_cell_value(image.data, image.stride, image.width, image.height, map.map_u.data(),
                                     map.map_v.data(), n, map.taps, i);
      if (out != nullptr) out[i] = v;
      accumulate_stat(v, &local);
    }
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp critical
#endif
    {
      total.s1 += local.s1;
      total.s2 += local.s2;
      total.n += local.n;
    }
  }
  return finish_stats(total);
}

std::vector<int> selection_order(const std::vector<double>& cost) {
  std::vector<int> order(cost.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return ranks_before(cost[a], a, cost[b], b); });
  return order;
}

void sort_population(std::vector<Motion>* pop, std::vector<double>* cost, std::vector<std::uint32_t>* count) {
  const int n = static_cast<int>(pop->size());
  const std::vector<int> order = selection_order(*cost);
  std::vector<Motion> p2(n);
  std::vector<double> c2(n);
  std::vector<std::uint32_t> n2(n);
  for (int i = 0; i < n; ++i) {
    p2[i] = (*pop)[order[i]];
    c2[i] = (*cost)[order[i]];
    n2[i] = (*count)[order[i]];
  }
  pop->swap(p2);
  cost->swap(c2);
  count->swap(n2);
}

namespace {

class CpuBackend final : public Backend {
 public:
  std::string name() const override { return "cpu"; }

  void configure(const BevMap& map, const GaParams& params, const std::vector<Motion>& lut) override {
    check_ga_params(params);
    map_ = map;
    params_ = params;
    lut_ = lut;
    const std::size_t n = static_cast<std::size_t>(map_.grid.rows) * map_.grid.cols;
    for (auto& b : bev_) b.assign(n, 0.0f);
  }

  FrameStats load_frame(const ImageView& image, int slot) override {
    check_slot(slot);
    slot_stats_[slot] = resample_bev(map_, image, bev_[slot].data());
    return slot_stats_[slot];
  }

  SearchResult search(int ref_slot, int cur_slot, const Motion& prior, std::uint32_t frame,
                      const SearchControl& control) override {
    check_slot(ref_slot);
    check_slot(cur_slot);
    Corridor corridor;
    const GaParams params = search_params(params_, map_, control, &corridor);
    corridor_cells(corridor, &cells_);  // once per search, not once per candidate
    reference_samples(ref_slot, cells_, &ref_);
    const int P = params.population;
    const int half = P / 2;
    std::vector<Motion> pop(P);
    std::vector<double> cost(P, kInvalidCost);
    std::vector<std::uint32_t> count(P, 0);
    // Eq. 7: seed population from the LUT and the constant-velocity prior.
    for (int i = 0; i < P; ++i)
      pop[i] = seed_candidate(i, params, lut_.data(), static_cast<int>(lut_.size()), prior, frame);
    evaluate_range(cur_slot, pop, &cost, &count, 0, P, params, ref_);
    sort_population(&pop, &cost, &count);
    GaProgress prog;
    bool stop = ga_update(&prog, cost[0], params);
    while (!stop) {
      prog.generation += 1;
      // Eq. 11-13: the best half survives; the other half is refilled by mutation and crossover.
      for (int s = half; s < P; ++s) pop[s] = make_child(s, prog.generation, params, pop.data(), half, frame);
      evaluate_range(cur_slot, pop, &cost, &count, half, P, params, ref_);
      sort_population(&pop, &cost, &count);
      stop = ga_update(&prog, cost[0], params);  // eq. 14
    }
    SearchResult r;
    r.motion = pop[0];
    r.cost = cost[0];
    r.overlap = count[0];
    r.generations = prog.generation;
    r.evaluations = static_cast<std::uint64_t>(P) + static_cast<std::uint64_t>(prog.generation) * (P - half);
    return r;
  }

  std::vector<double> evaluate(int ref_slot, int cur_slot, const std::vector<Motion>& candidates,
                               std::vector<std::uint32_t>* overlap, const Corridor& corridor) override {
    check_slot(ref_slot);
    check_slot(cur_slot);
    std::vector<double> cost(candidates.size(), kInvalidCost);
    std::vector<std::uint32_t> count(candidates.size(), 0);
    SearchControl control;
    control.corridor = corridor;
    Corridor used;
    const GaParams params = search_params(params_, map_, control, &used);
    std::vector<std::int32_t> cells;
    corridor_cells(used, &cells);
    RefSamples ref;
    reference_samples(ref_slot, cells, &ref);
    evaluate_range(cur_slot, candidates, &cost, &count, 0, static_cast<int>(candidates.size()), params, ref);
    if (overlap) *overlap = count;
    return cost;
  }

  std::vector<float> bev(int slot) const override {
    check_slot(slot);
    return bev_[slot];
  }

 private:
  static void check_slot(int slot) {
    if (slot < 0 || slot >= kSlots) throw BackendError("BEV slot must be 0, 1 or 2");
  }

  // The reference cells in `corridor` (in_corridor: the CUDA kernel marks its slices alike), in map order.
  void corridor_cells(const Corridor& corridor, std::vector<std::int32_t>* out) const {
    out->clear();
    for (const std::int32_t c : map_.cells) {
      float fr, fc;
      cell_coords(map_.grid, c, &fr, &fc);
      if (in_corridor(map_.grid, corridor, fr, fc)) out->push_back(c);
    }
  }

  // A search's reference samples, gathered once per search as the CUDA kernel gathers its slices: the
  // value of BEV k and the row and column (as floats) of each reference cell.
  struct RefSamples {
    std::vector<float> value, r, c;
  };

  void reference_samples(int ref_slot, const std::vector<std::int32_t>& cells, RefSamples* out) const {
    const float* ref = bev_[ref_slot].data();
    const std::size_t n = cells.size();
    out->value.resize(n);
    out->r.resize(n);
    out->c.resize(n);
    for (std::size_t k = 0; k < n; ++k) {
      out->value[k] = ref[cells[k]];
      cell_coords(map_.grid, cells[k], &out->r[k], &out->c[k]);
    }
  }

  // Eq. 8-10 for candidates [begin, end) over the reference samples `ref`: the shared per-sample cost
  // (accumulate_sample, the CUDA kernel's innermost step), kInterleave candidates per pass over the
  // samples, so each sample is read once for all of them and their independent chains overlap. The
  // sums are integers, so the costs do not depend on the grouping.
  void evaluate_range(int cur_slot, const std::vector<Motion>& pop, std::vector<double>* cost,
                      std::vector<std::uint32_t>* count, int begin, int end, const GaParams& params,
                      const RefSamples& ref) const {
    constexpr int kInterleave = 4;
    const float* cur = bev_[cur_slot].data();
    const std::uint8_t* valid4 = map_.valid4.data();
    const int n = static_cast<int>(ref.value.size());
    const float* rv = ref.value.data();
    const float* rr = ref.r.data();
    const float* rc = ref.c.data();
    const int groups = (end - begin + kInterleave - 1) / kInterleave;
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp parallel for schedule(dynamic, 1)
#endif
    for (int g = 0; g < groups; ++g) {
      const int first = begin + g * kInterleave;
      const int m = std::min(kInterleave, end - first);
      WarpCoeffs w[kInterleave];
      CostAccum acc[kInterleave];
      for (int j = 0; j < m; ++j) w[j] = warp_coeffs(map_.grid, pop[first + j]);
      if (m == kInterleave) {  // a constant trip count (one loop for both: 0.99-1.26x the time, PERFORMANCE)
        for (int k = 0; k < n; ++k)
          for (int j = 0; j < kInterleave; ++j)
            accumulate_sample(rv[k], rr[k], rc[k], cur, valid4, map_.grid, w[j], params.clamp_sq, &acc[j]);
      } else {
        for (int k = 0; k < n; ++k)
          for (int j = 0; j < m; ++j)
            accumulate_sample(rv[k], rr[k], rc[k], cur, valid4, map_.grid, w[j], params.clamp_sq, &acc[j]);
      }
      for (int j = 0; j < m; ++j) {
        (*cost)[first + j] = finish_cost(acc[j], params.min_count);
        (*count)[first + j] = acc[j].count;
      }
    }
  }

  BevMap map_;
  GaParams params_;
  std::vector<Motion> lut_;
  std::vector<float> bev_[kSlots];
  std::vector<std::int32_t> cells_;  // the current search's reference cells (corridor_cells)
  RefSamples ref_;                   // and their samples (reference_samples)
};

}  // namespace

std::unique_ptr<Backend> make_cpu_backend() { return std::make_unique<CpuBackend>(); }

}  // namespace egoga
