#pragma once
/// Genetic operators of the search (paper eq. 7, 11-14), shared by host and device.
///
/// Every operator is a pure function of its inputs and of Philox draws keyed by
/// (seed, frame, generation, individual), so the CPU loop and the CUDA kernels build the same
/// populations. Selection is a sort by (cost, position): ties resolve the same way everywhere.

#include <cstdint>

#include "egoga/hd.hpp"
#include "egoga/philox.hpp"
#include "egoga/types.hpp"

namespace egoga {

/// Half-widths of the four ground-plane genes of a Motion [rad].
struct PlaneSigma {
  float pitch = 0.0f;
  float dpitch = 0.0f;
  float roll = 0.0f;
  float droll = 0.0f;
};

/// Numeric parameters of one search, as the operators see them (a POD copy of GaConfig).
struct GaParams {
  int population = 64;          ///< 2^alpha candidates (4..1024)
  int max_iter = 40;            ///< eq. 14: MAX_iter generations after the seed
  double cost_threshold = 0.0;  ///< eq. 14: stop when the best MSE is below this
  int stall_generations = 5;    ///< stop after this many generations without improvement
  double stall_rel_tol = 1e-4;  ///< improvement smaller than this (relative) counts as none
  int prior_seeds = 8;          ///< constant-velocity seeds: the prior itself + perturbed copies
  Motion seed_sigma{0.10f, 0.03f, 0.005f};      ///< eq. 7: half-width of seed perturbations
  Motion mutation_sigma{0.05f, 0.02f, 0.004f};  ///< eq. 12: half-width of mutations at gen 1
  /// Half-widths of the ground-plane genes (pitch, dpitch, roll, droll) [rad]: seeds and
  /// mutations at gen 1 (all zero: the paper's 3-DoF search on the nominal mounting). Consecutive
  /// KITTI frames differ by 0.15 deg (0.0026 rad) in pitch (std) and less in roll.
  PlaneSigma plane_seed_sigma{0.008f, 0.005f, 0.008f, 0.0f};
  PlaneSigma plane_mutation_sigma{0.002f, 0.003f, 0.002f, 0.0f};
  float mutation_decay = 0.85f;      ///< mutation half-width shrinks by this each generation
  float mutation_min_scale = 0.05f;  ///< ... down to this fraction of mutation_sigma
  float crossover_rate = 0.3f;       ///< probability that a child is a crossover (eq. 13)
  float clamp_sq = 1.0e30f;          ///< squared residuals are clamped here (grey levels^2)
  std::uint32_t min_count = 1;       ///< minimum overlap in cells (from min_overlap * valid cells)
  std::uint64_t seed = 0;            ///< user seed of the Philox key
  /// Set per search by Odometry (not a user option): a LockedGenes mask of the rotation genes that
  /// stay the prior's in every candidate (measured outside the search, a RotationPrior).
  std::uint32_t locked = 0u;
  /// Set per search by Odometry (not a user option): the LUT's motions seed this search times this,
  /// the pair's frame interval over the LUT's (OdometryConfig::lut_dt); 1 seeds them as they are.
  float lut_scale = 1.0f;
};

/// Bits of GaParams::locked.
enum LockedGenes : std::uint32_t {
  kLockDtheta = 1u << 0,
  kLockDpitch = 1u << 1,
  kLockDroll = 1u << 2,
};

/// The plane half-widths that a search may move: not those of locked genes.
EGOGA_HD PlaneSigma free_plane_sigma(const PlaneSigma& s, std::uint32_t locked) {
  PlaneSigma r = s;
  if (locked & kLockDpitch) r.dpitch = 0.0f;
  if (locked & kLockDroll) r.droll = 0.0f;
  return r;
}

/// Adds uniform offsets of half-widths `sigma * scale` to the plane genes of `m`, from `r`.
EGOGA_HD void perturb_plane(Motion* m, const PlaneSigma& sigma, float scale, const Philox4& r) {
  m->pitch += sigma.pitch * scale * to_symmetric(r.v[0]);
  m->dpitch += sigma.dpitch * scale * to_symmetric(r.v[1]);
  m->roll += sigma.roll * scale * to_symmetric(r.v[2]);
  m->droll += sigma.droll * scale * to_symmetric(r.v[3]);
}

/// Eq. 7: candidate `i` of the seed population. Slots [0, prior_seeds) hold the constant-velocity
/// prior (slot 0 unperturbed), the rest cycle through the LUT, except the last slot, which holds no
/// motion at all (a stop, or a repeated frame, is found whatever the prior and the LUT). All but
/// slot 0 and the last get a uniform perturbation of half-width seed_sigma. The plane genes of every seed start from the prior's
/// (the attitude carried over from the previous frame) and are perturbed by plane_seed_sigma.
/// Genes locked by p.locked keep the prior's value in every seed (LUT entries and the zero-motion
/// slot then give the translation only).
EGOGA_HD Motion seed_candidate(int i, const GaParams& p, const Motion* lut, int lut_size,
                               const Motion& prior, std::uint32_t frame) {
  const int n_prior = (lut_size > 0) ? p.prior_seeds : p.population;
  Motion base = prior;
  if (i == 0) return base;
  if (i == p.population - 1) {
    base.dx = 0.0f;
    base.dy = 0.0f;
    if (!(p.locked & kLockDtheta)) base.dtheta = 0.0f;
    return base;
  }
  if (i >= n_prior) {
    const Motion& l = lut[(i - n_prior) % lut_size];
    base.dx = l.dx * p.lut_scale;
    base.dy = l.dy * p.lut_scale;
    if (!(p.locked & kLockDtheta)) base.dtheta = l.dtheta * p.lut_scale;
  }
  const Philox4 r = draw(p.seed, frame, 0u, static_cast<std::uint32_t>(i), kRngSeed);
  base.dx += p.seed_sigma.dx * to_symmetric(r.v[0]);
  base.dy += p.seed_sigma.dy * to_symmetric(r.v[1]);
  if (!(p.locked & kLockDtheta)) base.dtheta += p.seed_sigma.dtheta * to_symmetric(r.v[2]);
  perturb_plane(&base, free_plane_sigma(p.plane_seed_sigma, p.locked), 1.0f, draw(p.seed, frame, 0u, static_cast<std::uint32_t>(i), kRngPlane));
  return base;
}

/// Number of LUT entries that seed a search (eq. 7): the slots after the prior seeds and before the
/// zero-motion slot, each holding one entry while the LUT lasts (see seed_candidate).
EGOGA_HD int lut_seed_count(const GaParams& p, int lut_size) {
  if (lut_size <= 0) return 0;
  const int slots = p.population - p.prior_seeds - 1;
  if (slots <= 0) return 0;
  return slots < lut_size ? slots : lut_size;
}

/// Mutation half-width scale at generation g >= 1: decay^(g-1), floored at mutation_min_scale. The
/// product is taken step by step (host and device round alike) and stops at the floor or where a step
/// no longer changes it (decay 1, or 0 reached): the scale never grows again (0 < decay <= 1), so the
/// result is the full product's, after the steps the floor takes (19 at the defaults), not one per
/// generation (generation 2^31 - 1 took minutes).
EGOGA_HD float mutation_scale(const GaParams& p, int generation) {
  float s = 1.0f;
  for (int g = 1; g < generation && !(s < p.mutation_min_scale); ++g) {
    const float next = s * p.mutation_decay;
    if (next == s) break;
    s = next;
  }
  return (s < p.mutation_min_scale) ? p.mutation_min_scale : s;
}

/// Eq. 12-13: child in slot `slot` (>= half) of generation `generation`, bred from the sorted
/// elite half `elite[0..half)`. A crossover averages two distinct parents; a mutation adds a
/// uniform offset of half-width mutation_sigma * mutation_scale to one parent.
EGOGA_HD Motion make_child(int slot, int generation, const GaParams& p, const Motion* elite, int half,
                           std::uint32_t frame) {
  const Philox4 r = draw(p.seed, frame, static_cast<std::uint32_t>(generation),
                         static_cast<std::uint32_t>(slot), kRngChoice);
  int a = static_cast<int>(to_unit(r.v[1]) * static_cast<float>(half));
  if (a >= half) a = half - 1;
  if (half > 1 && to_unit(r.v[0]) < p.crossover_rate) {
    int b = static_cast<int>(to_unit(r.v[2]) * static_cast<float>(half - 1));
    if (b >= half - 1) b = half - 2;
    if (b >= a) b += 1;  // b uniform over the other parents
    Motion c;
    c.dx = 0.5f * (elite[a].dx + elite[b].dx);
    c.dy = 0.5f * (elite[a].dy + elite[b].dy);
    c.dtheta = 0.5f * (elite[a].dtheta + elite[b].dtheta);
    c.pitch = 0.5f * (elite[a].pitch + elite[b].pitch);
    c.dpitch = 0.5f * (elite[a].dpitch + elite[b].dpitch);
    c.roll = 0.5f * (elite[a].roll + elite[b].roll);
    c.droll = 0.5f * (elite[a].droll + elite[b].droll);
    return c;
  }
  const Philox4 m = draw(p.seed, frame, static_cast<std::uint32_t>(generation),
                         static_cast<std::uint32_t>(slot), kRngMutation);
  const float s = mutation_scale(p, generation);
  Motion c = elite[a];
  c.dx += p.mutation_sigma.dx * s * to_symmetric(m.v[0]);
  c.dy += p.mutation_sigma.dy * s * to_symmetric(m.v[1]);
  if (!(p.locked & kLockDtheta)) c.dtheta += p.mutation_sigma.dtheta * s * to_symmetric(m.v[2]);
  perturb_plane(&c, free_plane_sigma(p.plane_mutation_sigma, p.locked), s,
                draw(p.seed, frame, static_cast<std::uint32_t>(generation), static_cast<std::uint32_t>(slot), kRngPlane));
  return c;
}

/// Selection order: true when (cost_a, pos_a) ranks before (cost_b, pos_b).
EGOGA_HD bool ranks_before(double cost_a, int pos_a, double cost_b, int pos_b) {
  return cost_a < cost_b || (cost_a == cost_b && pos_a < pos_b);
}

/// Bookkeeping of the stopping test (eq. 14 plus a stall rule), updated once per generation.
struct GaProgress {
  double best = 1.0e300;   ///< best cost so far
  int generation = 0;      ///< generations completed after the seed
  int stalled = 0;         ///< consecutive generations without a relative improvement
};

/// Update `s` with the best cost after a generation; returns true when the search must stop.
EGOGA_HD bool ga_update(GaProgress* s, double best_now, const GaParams& p) {
  if (best_now < s->best * (1.0 - p.stall_rel_tol)) {
    s->stalled = 0;
  } else {
    s->stalled += 1;
  }
  if (best_now < s->best) s->best = best_now;
  if (s->best < p.cost_threshold) return true;                       // eq. 14: cost under th
  if (s->generation >= p.max_iter) return true;                      // eq. 14: MAX_iter
  if (p.stall_generations > 0 && s->stalled >= p.stall_generations) return true;
  return false;
}

}  // namespace egoga
