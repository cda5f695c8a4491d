//! Convergence diagnostics per coordinate over several chains (Vehtari,
//! Gelman, Simpson, Carpenter & Bürkner 2021, "Rank-normalization, folding,
//! and localization: an improved R̂").
//!
//! - [`rhat`]: max of the rank-normalised split-R̂ and the rank-normalised
//!   split-R̂ of the folded draws `|θ − median|` (their eq. 4–5 plus §4.2).
//!   [`rhat_basic`]: classic split-R̂ (Gelman et al. BDA3 eq. 11.4) on raw draws.
//! - [`ess_bulk`]: ESS of the rank-normalised split chains; [`ess_basic`]:
//!   the same on raw split chains. Both use the multi-chain autocorrelation
//!   `ρ_t = 1 − (W − mean_m γ_{m,t}) / var⁺` (direct O(N · T) sums, T = lag
//!   where the estimate is cut) and Geyer's initial monotone sequence:
//!   `P_k = ρ_{2k} + ρ_{2k+1}` summed while positive, made non-increasing,
//!   `τ = −1 + 2 Σ P_k` (floored at `1/log10(MN)` as Stan does), `ESS = M N / τ`.
//!
//! Defined values: a coordinate constant over all draws (zero width) gets
//! `R̂ = 1` and `ESS = M N` (chains × shortest length). Chains constant within but
//! different between chains give `R̂ = +inf`. Fewer than 4 draws per chain
//! or fewer than 1 chain: NaN. Chains of unequal length are truncated to the
//! shortest.

use statrs::distribution::{ContinuousCDF, Normal};

/// Splits each chain into halves (the middle draw of odd chains is dropped),
/// truncating to the shortest chain first.
pub fn split_chains(chains: &[&[f64]]) -> Vec<Vec<f64>> {
    let n = chains.iter().map(|c| c.len()).min().unwrap_or(0);
    let h = n / 2;
    chains
        .iter()
        .flat_map(|c| [c[..h].to_vec(), c[n - h..n].to_vec()])
        .collect()
}

/// Rank-normalises pooled draws: average ranks `r` (ties), `Φ⁻¹((r − 3/8)/(S + 1/4))`.
pub fn rank_normalise(chains: &[Vec<f64>]) -> Vec<Vec<f64>> {
    rank_normalise_sorted(chains).0
}

/// [`rank_normalise`] and the pooled draws in ascending order (its sort,
/// reused for the median and the tail quantiles).
fn rank_normalise_sorted(chains: &[Vec<f64>]) -> (Vec<Vec<f64>>, Vec<f64>) {
    let all = pooled_sorted(chains);
    let ranked = ranks_of_sorted(chains, &all);
    (ranked, all.into_iter().map(|t| t.0).collect())
}

/// Every draw as (value, chain, index), in ascending order of value.
fn pooled_sorted(chains: &[Vec<f64>]) -> Vec<(f64, usize, usize)> {
    let mut all: Vec<(f64, usize, usize)> = chains
        .iter()
        .enumerate()
        .flat_map(|(c, v)| v.iter().enumerate().map(move |(i, &x)| (x, c, i)))
        .collect();
    // Unstable is enough: elements equal under total_cmp are bitwise equal
    // and get one (average) rank, so the order among them cannot show.
    all.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    all
}

/// The rank-normalised draws of `chains`, given all of them in ascending
/// order (`all`, as [`pooled_sorted`] returns them).
fn ranks_of_sorted(chains: &[Vec<f64>], all: &[(f64, usize, usize)]) -> Vec<Vec<f64>> {
    let s = all.len() as f64;
    let normal = Normal::standard();
    // Φ⁻¹ of the integer ranks depends only on S: computed once per S and
    // thread (the diagnostics rank-normalise every actuator of every frame).
    thread_local! {
        static TABLE: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    let table = TABLE.with(|t| {
        let mut t = t.borrow_mut();
        if t.len() != all.len() {
            *t = (1..=all.len())
                .map(|r| normal.inverse_cdf((r as f64 - 0.375) / (s + 0.25)))
                .collect();
        }
        t.clone()
    });
    let mut out: Vec<Vec<f64>> = chains.iter().map(|c| vec![0.0; c.len()]).collect();
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let z = if i == j {
            table[i]
        } else {
            let rank = (i + j) as f64 / 2.0 + 1.0;
            normal.inverse_cdf((rank - 0.375) / (s + 0.25))
        };
        for &(_, c, k) in &all[i..=j] {
            out[c][k] = z;
        }
        i = j + 1;
    }
    out
}

/// The folded draws `|x − med|` in ascending order, from the draws in
/// ascending order: below `med` the folded values fall, from it on they
/// rise (rounding is monotone), so a merge of the two runs sorts them in
/// O(S) instead of a second sort.
fn folded_sorted(all: &[(f64, usize, usize)], med: f64) -> Vec<(f64, usize, usize)> {
    let split = all.partition_point(|t| t.0 < med);
    let fold = |t: &(f64, usize, usize)| ((t.0 - med).abs(), t.1, t.2);
    let mut below = all[..split].iter().rev().map(fold).peekable();
    let mut above = all[split..].iter().map(fold).peekable();
    let mut out = Vec::with_capacity(all.len());
    while let (Some(a), Some(b)) = (below.peek(), above.peek()) {
        let next = if a.0.total_cmp(&b.0).is_le() {
            below.next()
        } else {
            above.next()
        };
        out.extend(next);
    }
    out.extend(below);
    out.extend(above);
    out
}

fn is_constant(chains: &[Vec<f64>]) -> bool {
    let mut it = chains.iter().flatten();
    match it.next() {
        Some(&first) => it.all(|&x| x == first),
        None => true,
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// (W, var⁺, chain means) of equal-length chains.
fn variances(chains: &[Vec<f64>]) -> (f64, f64, Vec<f64>) {
    let n = chains[0].len() as f64;
    let mu: Vec<f64> = chains.iter().map(|c| mean(c)).collect();
    let w = chains
        .iter()
        .zip(&mu)
        .map(|(c, m)| c.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0))
        .sum::<f64>()
        / chains.len() as f64;
    let grand = mean(&mu);
    let b_over_n = if chains.len() > 1 {
        mu.iter().map(|m| (m - grand) * (m - grand)).sum::<f64>() / (chains.len() - 1) as f64
    } else {
        0.0
    };
    (w, w * (n - 1.0) / n + b_over_n, mu)
}

fn valid(chains: &[Vec<f64>]) -> bool {
    !chains.is_empty() && chains[0].len() >= 2
}

/// R̂ of (already split) chains.
fn rhat_of(chains: &[Vec<f64>]) -> f64 {
    if !valid(chains) {
        return f64::NAN;
    }
    if is_constant(chains) {
        return 1.0;
    }
    if chains.iter().all(|c| c.iter().all(|&x| x == c[0])) {
        return f64::INFINITY;
    }
    let (w, var_plus, _) = variances(chains);
    (var_plus / w).sqrt()
}

/// ESS of (already split) chains.
fn ess_of(chains: &[Vec<f64>]) -> f64 {
    if !valid(chains) {
        return f64::NAN;
    }
    let n = chains[0].len();
    let total = (chains.len() * n) as f64;
    if is_constant(chains) {
        return total;
    }
    let (w, var_plus, mu) = variances(chains);
    if var_plus == 0.0 {
        return total;
    }
    let nf = n as f64;
    let rho = |t: usize| -> f64 {
        let g: f64 = chains
            .iter()
            .zip(&mu)
            .map(|(c, m)| (0..n - t).map(|i| (c[i] - m) * (c[i + t] - m)).sum::<f64>() / nf)
            .sum::<f64>()
            / chains.len() as f64;
        1.0 - (w - g) / var_plus
    };
    let mut sum = 0.0;
    let mut prev = f64::INFINITY;
    let mut k = 0;
    while 2 * k + 1 < n {
        let p = if k == 0 {
            1.0 + rho(1)
        } else {
            rho(2 * k) + rho(2 * k + 1)
        };
        if p.is_nan() || p <= 0.0 {
            break;
        }
        let p = p.min(prev);
        sum += p;
        prev = p;
        k += 1;
    }
    let tau = (-1.0 + 2.0 * sum).max(1.0 / total.log10());
    total / tau
}

/// Rank-normalised split-R̂, max of bulk and folded (see module docs).
pub fn rhat(chains: &[&[f64]]) -> f64 {
    rhat_and_ess_bulk(chains).0
}

/// [`rhat`] and [`ess_bulk`] from one rank normalisation.
pub fn rhat_and_ess_bulk(chains: &[&[f64]]) -> (f64, f64) {
    let split = split_chains(chains);
    if !valid(&split) {
        return (f64::NAN, f64::NAN);
    }
    let (r, e, _) = rhat_and_ess_of_split(chains, &split);
    (r, e)
}

/// [`rhat`], [`ess_bulk`] and [`ess_tail`] from one split and one sort
/// of the pooled draws (what the per-frame diagnostics need per actuator).
pub fn rhat_ess_bulk_tail(chains: &[&[f64]]) -> (f64, f64, f64) {
    let split = split_chains(chains);
    if !valid(&split) {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let (r, e, sorted) = rhat_and_ess_of_split(chains, &split);
    (r, e, tail_of_split(chains, &split, &sorted))
}

/// R̂, bulk ESS and the sorted pooled draws of valid split chains.
fn rhat_and_ess_of_split(chains: &[&[f64]], split: &[Vec<f64>]) -> (f64, f64, Vec<f64>) {
    let all = pooled_sorted(split);
    let ranked = ranks_of_sorted(split, &all);
    let ess = if is_constant(split) {
        total_draws(chains)
    } else {
        ess_of(&ranked)
    };
    let bulk = rhat_of(&ranked);
    let med = all[all.len() / 2].0;
    let tail = rhat_of(&ranks_of_sorted(split, &folded_sorted(&all, med)));
    (bulk.max(tail), ess, all.into_iter().map(|t| t.0).collect())
}

/// Classic split-R̂ on raw draws.
pub fn rhat_basic(chains: &[&[f64]]) -> f64 {
    rhat_of(&split_chains(chains))
}

/// Bulk ESS: Geyer-IMS ESS of the rank-normalised split chains.
pub fn ess_bulk(chains: &[&[f64]]) -> f64 {
    let split = split_chains(chains);
    if !valid(&split) {
        return f64::NAN;
    }
    if is_constant(&split) {
        return total_draws(chains);
    }
    ess_of(&rank_normalise(&split))
}

/// `M · N` with `N` the shortest chain (the ESS of a constant coordinate).
fn total_draws(chains: &[&[f64]]) -> f64 {
    (chains.len() * chains.iter().map(|c| c.len()).min().unwrap_or(0)) as f64
}

/// Tail ESS (Vehtari et al. 2021 §4.3): the smaller ESS of the indicators
/// `θ ≤ q05` and `θ ≤ q95` (pooled quantiles) on split chains. Ranges and
/// r_i live in the tails, where bulk ESS can look fine while the extremes
/// are still poorly explored.
pub fn ess_tail(chains: &[&[f64]]) -> f64 {
    let split = split_chains(chains);
    if !valid(&split) {
        return f64::NAN;
    }
    let mut pooled: Vec<f64> = split.iter().flatten().copied().collect();
    pooled.sort_unstable_by(f64::total_cmp);
    tail_of_split(chains, &split, &pooled)
}

/// [`ess_tail`] of valid split chains with their pooled draws `sorted`.
fn tail_of_split(chains: &[&[f64]], split: &[Vec<f64>], sorted: &[f64]) -> f64 {
    if is_constant(split) {
        return total_draws(chains);
    }
    let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
    [q(0.05), q(0.95)]
        .iter()
        .map(|&qv| {
            let ind: Vec<Vec<f64>> = split
                .iter()
                .map(|c| c.iter().map(|&x| f64::from(u8::from(x <= qv))).collect())
                .collect();
            if is_constant(&ind) {
                total_draws(chains)
            } else {
                ess_of(&ind)
            }
        })
        .fold(f64::INFINITY, f64::min)
}

/// Monte Carlo standard error of the mean: sd / sqrt(ESS of the raw draws).
pub fn mcse_mean(chains: &[&[f64]]) -> f64 {
    let ess = ess_basic(chains);
    let n = chains.iter().map(|c| c.len()).min().unwrap_or(0);
    let pooled: Vec<f64> = chains.iter().flat_map(|c| c[..n].iter().copied()).collect();
    if pooled.len() < 2 || !ess.is_finite() || ess <= 0.0 {
        return f64::NAN;
    }
    let mu = mean(&pooled);
    let var = pooled.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / (pooled.len() - 1) as f64;
    (var / ess).sqrt()
}

/// Geyer-IMS ESS of the raw split chains.
pub fn ess_basic(chains: &[&[f64]]) -> f64 {
    let split = split_chains(chains);
    if valid(&split) && is_constant(&split) {
        return total_draws(chains);
    }
    ess_of(&split)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The folded draws' ranks by the merge equal those of sorting
    /// `|x − med|` afresh, bit for bit: continuous draws, draws on a grid
    /// (ties, and values symmetric about the median, whose folded values
    /// tie across the two runs), a constant chain set.
    #[test]
    fn folded_ranks_by_merge_equal_a_fresh_sort() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
        let mut cases: Vec<Vec<Vec<f64>>> = Vec::new();
        for n in [2usize, 3, 8, 37, 150] {
            cases.push(
                (0..8)
                    .map(|_| (0..n).map(|_| rng.random::<f64>()).collect())
                    .collect(),
            );
            cases.push(
                (0..8)
                    .map(|_| {
                        (0..n)
                            .map(|_| f64::from(rng.random_range(0..7u8)) * 0.1)
                            .collect()
                    })
                    .collect(),
            );
        }
        cases.push(vec![vec![0.3; 5]; 4]);
        for chains in &cases {
            let all = pooled_sorted(chains);
            let med = all[all.len() / 2].0;
            let folded: Vec<Vec<f64>> = chains
                .iter()
                .map(|c| c.iter().map(|x| (x - med).abs()).collect())
                .collect();
            let merged = folded_sorted(&all, med);
            assert!(merged.windows(2).all(|w| w[0].0 <= w[1].0));
            let by_merge = ranks_of_sorted(chains, &merged);
            let by_sort = rank_normalise(&folded);
            let bits = |v: &Vec<Vec<f64>>| -> Vec<u64> {
                v.iter().flatten().map(|x| x.to_bits()).collect()
            };
            assert_eq!(bits(&by_merge), bits(&by_sort));
        }
    }
}
