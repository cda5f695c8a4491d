//! Basis properties and feasibility of every emitted draw, over random
//! frames (proptest) and one long (1e7-step) chain.

mod common;
use common::*;
use musclespace_samplers::*;
use proptest::prelude::*;

/// Sink asserting every draw is feasible.
struct CheckSink<'a> {
    problem: &'a FrameProblem,
    m: usize,
    worst: f64,
    n: u64,
}

impl SampleSink for CheckSink<'_> {
    type Error = String;
    fn batch(&mut self, _f: usize, _c: usize, first: u64, samples: &[f64]) -> Result<bool, String> {
        if first != self.n {
            return Err(format!("first_step {first} != {}", self.n));
        }
        let tol = self.problem.residual_tol();
        for x in samples.chunks_exact(self.m) {
            for (i, &xi) in x.iter().enumerate() {
                if !(self.problem.lo[i] <= xi && xi <= self.problem.hi[i]) {
                    return Err(format!("x[{i}] = {xi} outside bounds"));
                }
            }
            let r = self.problem.residual_inf(x);
            self.worst = self.worst.max(r);
            if r > tol {
                return Err(format!("residual {r:e} > {tol:e}"));
            }
            self.n += 1;
        }
        Ok(true)
    }
}

fn check_basis(problem: &FrameProblem, basis: &Basis) {
    let (n, m, d) = (problem.n_rows, problem.n_cols, basis.dim);
    for j in 0..d {
        for k in 0..d {
            let dot: f64 = basis
                .column(j)
                .iter()
                .zip(basis.column(k))
                .map(|(a, b)| a * b)
                .sum();
            let want = if j == k { 1.0 } else { 0.0 };
            assert!((dot - want).abs() < 1e-12, "NᵀN[{j},{k}] = {dot}");
        }
        for row in problem.a.chunks_exact(m) {
            let an: f64 = row.iter().zip(basis.column(j)).map(|(a, b)| a * b).sum();
            assert!(an.abs() < 1e-12, "(A N)[.,{j}] = {an}");
        }
    }
    assert!(problem.residual_inf(&basis.a_p) <= problem.residual_tol());
    assert_eq!(basis.rank + d, m);
    assert!(basis.rank <= n);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn random_frames_basis_and_draws_feasible(seed in any::<u64>(), n in 1usize..5, extra in 2usize..10, w in 0usize..7) {
        let m = n + extra;
        let (problem, x0) = random_problem(seed, n, m);
        let basis = Basis::new(&problem).unwrap();
        check_basis(&problem, &basis);
        prop_assert_eq!(basis.rank, n);
        let (cheb, r) = chebyshev_centre(&problem, &basis).unwrap();
        prop_assert!(r > 0.0 && problem.is_feasible(&cheb));
        // x0 is interior, so the Chebyshev radius is at least x0's.
        prop_assert!(r >= inscribed_radius(&problem, &basis, &x0) * (1.0 - 1e-6));
        let walk = walks()[w].1;
        let mut sink = CheckSink { problem: &problem, m, worst: 0.0, n: 0 };
        let mut rng = stream(seed, 0, 0);
        let cfg = ChainConfig { refresh_every: 97, ..ChainConfig::new(walk, 700, 3, 200) };
        let rep = run_chain(&problem, &basis, &cheb, &cfg, &mut rng, 0, 0, &mut sink).unwrap();
        prop_assert_eq!(sink.n, 700);
        prop_assert_eq!(rep.emitted, 700);
        prop_assert_eq!(rep.steps, 200 + 700 * 3);
        prop_assert!(rep.max_residual <= problem.residual_tol());
    }

    #[test]
    fn starts_are_feasible(seed in any::<u64>(), fraction in 0.01f64..1.0, nudge in 1e-4f64..0.5) {
        let (problem, x0) = random_problem(seed, 3, 9);
        let basis = Basis::new(&problem).unwrap();
        let (cheb, _) = chebyshev_centre(&problem, &basis).unwrap();
        for start in [Start::Chebyshev, Start::Toward { point: x0.clone(), fraction }, Start::MetabolicaNudge { point: x0.clone(), nudge }] {
            let x = resolve_start(&problem, &basis, &cheb, &start).unwrap();
            prop_assert!(problem.is_feasible(&x));
            if let Start::MetabolicaNudge { .. } = start {
                let moved: f64 = x.iter().zip(&x0).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                let dist: f64 = cheb.iter().zip(&x0).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                prop_assert!((moved - nudge.min(dist)).abs() < 1e-9, "moved {} nudge {}", moved, nudge);
            }
        }
    }
}

#[test]
fn long_coordinate_chain_stays_feasible() {
    // 1e7 steps (1e6 checked draws, thin 10) on a 5 × 43 frame.
    let (problem, _) = random_problem(2024, 5, 43);
    let basis = Basis::new(&problem).unwrap();
    let (cheb, _) = chebyshev_centre(&problem, &basis).unwrap();
    let mut sink = CheckSink {
        problem: &problem,
        m: 43,
        worst: 0.0,
        n: 0,
    };
    let cfg = ChainConfig::new(
        Walk::CoordinateHitAndRun { rounding: true },
        1_000_000,
        10,
        10_000,
    );
    let rep = run_chain(
        &problem,
        &basis,
        &cheb,
        &cfg,
        &mut stream(1, 0, 0),
        0,
        0,
        &mut sink,
    )
    .unwrap();
    assert_eq!(rep.steps, 10_010_000);
    assert_eq!(sink.n, 1_000_000);
    assert!(sink.worst < 1e-12, "worst residual {:e}", sink.worst);
}

#[test]
fn rank_deficient_and_fixed_muscles() {
    // Row 2 = 2·row 1 (rank 2 of 3 rows); muscle 4 fixed: x4 = 0.5 by row 3.
    let a = vec![
        1.0, 1.0, 1.0, 0.0, 0.0, //
        2.0, 2.0, 2.0, 0.0, 0.0, //
        0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    let problem = FrameProblem {
        n_rows: 3,
        n_cols: 5,
        a,
        b: vec![1.0, 2.0, 0.5],
        lo: vec![0.0; 5],
        hi: vec![1.0; 5],
    };
    let basis = Basis::new(&problem).unwrap();
    assert_eq!(basis.rank, 2);
    assert_eq!(basis.dim, 3);
    assert!(!basis.is_free(3) && basis.is_free(4));
    check_basis(&problem, &basis);
    let (cheb, _) = chebyshev_centre(&problem, &basis).unwrap();
    for (_, walk) in walks() {
        let mut sink = CheckSink {
            problem: &problem,
            m: 5,
            worst: 0.0,
            n: 0,
        };
        run_chain(
            &problem,
            &basis,
            &cheb,
            &ChainConfig::new(walk, 2000, 2, 500),
            &mut stream(5, 0, 0),
            0,
            0,
            &mut sink,
        )
        .unwrap();
        assert_eq!(sink.n, 2000);
    }
    // Inconsistent right-hand side for the dependent rows.
    let bad = FrameProblem {
        b: vec![1.0, 2.5, 0.5],
        ..problem
    };
    assert!(matches!(
        Basis::new(&bad),
        Err(BasisError::Inconsistent { .. })
    ));
}

#[test]
fn infeasible_flat_and_invalid_frames() {
    // Σx = 4 with 3 muscles in [0,1]: empty.
    let p = FrameProblem {
        b: vec![4.0],
        ..simplex(2)
    };
    let basis = Basis::new(&p).unwrap();
    assert!(
        matches!(
            chebyshev_centre(&p, &basis),
            Err(InteriorError::Infeasible { .. })
        ),
        "{:?}",
        chebyshev_centre(&p, &basis)
    );
    // Σx = 3: the single vertex (1,1,1), no interior.
    let p = FrameProblem {
        b: vec![3.0],
        ..simplex(2)
    };
    let basis = Basis::new(&p).unwrap();
    assert!(
        matches!(
            chebyshev_centre(&p, &basis),
            Err(InteriorError::NoInterior { .. })
        ),
        "{:?}",
        chebyshev_centre(&p, &basis)
    );
    // Square full-rank: d = 0.
    let p = FrameProblem {
        n_rows: 1,
        n_cols: 1,
        a: vec![2.0],
        b: vec![1.0],
        lo: vec![0.0],
        hi: vec![1.0],
    };
    let basis = Basis::new(&p).unwrap();
    assert!(matches!(
        chebyshev_centre(&p, &basis),
        Err(InteriorError::ZeroDimensional)
    ));
    // Validation.
    let mut p = simplex(2);
    p.lo[1] = f64::NAN;
    assert!(matches!(
        p.validate(),
        Err(ProblemError::NonFinite {
            field: "lo",
            index: 1
        })
    ));
    let mut p = simplex(2);
    p.lo[2] = 2.0;
    assert!(matches!(
        p.validate(),
        Err(ProblemError::EmptyBounds { muscle_idx: 2, .. })
    ));
    let mut p = simplex(2);
    p.b.push(0.0);
    assert!(matches!(
        Basis::new(&p),
        Err(BasisError::Problem(ProblemError::Dimension {
            field: "b",
            ..
        }))
    ));
    // A start outside the polytope is refused by the chain.
    let p = simplex(2);
    let basis = Basis::new(&p).unwrap();
    let r = run_chain(
        &p,
        &basis,
        &[0.5, 0.5, 0.5],
        &ChainConfig::new(Walk::HitAndRun { rounding: false }, 1, 1, 0),
        &mut stream(0, 0, 0),
        0,
        0,
        &mut CollectSink::default(),
    );
    assert!(matches!(r, Err(ChainError::Start(_))));
}

#[test]
fn sink_can_stop_early() {
    struct StopAfterOne(u32);
    impl SampleSink for StopAfterOne {
        type Error = ();
        fn batch(&mut self, _: usize, _: usize, _: u64, _: &[f64]) -> Result<bool, ()> {
            self.0 += 1;
            Ok(false)
        }
    }
    let p = simplex(3);
    let basis = Basis::new(&p).unwrap();
    let (cheb, _) = chebyshev_centre(&p, &basis).unwrap();
    let mut sink = StopAfterOne(0);
    let cfg = ChainConfig {
        batch: 10,
        ..ChainConfig::new(Walk::HitAndRun { rounding: false }, 1000, 1, 0)
    };
    let rep = run_chain(
        &p,
        &basis,
        &cheb,
        &cfg,
        &mut stream(0, 0, 0),
        0,
        0,
        &mut sink,
    )
    .unwrap();
    assert_eq!((sink.0, rep.emitted, rep.stopped_early), (1, 10, true));
}

#[test]
fn long_hit_and_run_and_random_walk_chains_stay_feasible() {
    // 1e7 steps each (1e5 checked draws, thin 100) on a 5 × 43 frame; the
    // sink checks every emitted draw against A x = b and the bounds.
    let (problem, _) = random_problem(2025, 5, 43);
    let basis = Basis::new(&problem).unwrap();
    let (cheb, _) = chebyshev_centre(&problem, &basis).unwrap();
    for walk in [
        Walk::HitAndRun { rounding: false },
        Walk::RandomWalk {
            step: StepSize::Tuned {
                target_acceptance: 0.25,
            },
        },
    ] {
        let mut sink = CheckSink {
            problem: &problem,
            m: 43,
            worst: 0.0,
            n: 0,
        };
        let cfg = ChainConfig::new(walk, 100_000, 100, 10_000);
        let rep = run_chain(
            &problem,
            &basis,
            &cheb,
            &cfg,
            &mut stream(2, 0, 0),
            0,
            0,
            &mut sink,
        )
        .unwrap();
        assert_eq!(rep.steps, 10_010_000, "{walk:?}");
        assert_eq!(sink.n, 100_000);
        assert!(
            sink.worst < 1e-12,
            "{walk:?}: worst residual {:e}",
            sink.worst
        );
    }
}

/// `ChainConfig::validate` refuses what cannot run, and `run_chain` says so
/// instead of running a chain that never moves.
#[test]
fn chain_configs_that_cannot_run_are_refused() {
    let (problem, _) = random_problem(7, 2, 6);
    let basis = Basis::new(&problem).unwrap();
    let start = chebyshev_centre(&problem, &basis).unwrap().0;
    let ok = ChainConfig::new(Walk::HitAndRun { rounding: false }, 10, 1, 10);
    assert!(ok.validate().is_ok());
    let bad = [
        ChainConfig {
            thin: 0,
            ..ok.clone()
        },
        ChainConfig {
            batch: 0,
            ..ok.clone()
        },
        ChainConfig {
            refresh_every: 0,
            ..ok.clone()
        },
        ChainConfig::new(
            Walk::RandomWalk {
                step: StepSize::Fixed(0.0),
            },
            10,
            1,
            10,
        ),
        ChainConfig::new(
            Walk::RandomWalk {
                step: StepSize::Fixed(f64::NAN),
            },
            10,
            1,
            10,
        ),
        ChainConfig::new(
            Walk::RandomWalk {
                step: StepSize::Fixed(-1.0),
            },
            10,
            1,
            10,
        ),
        ChainConfig::new(
            Walk::RandomWalk {
                step: StepSize::Tuned {
                    target_acceptance: 2.0,
                },
            },
            10,
            1,
            10,
        ),
    ];
    for cfg in &bad {
        assert!(cfg.validate().is_err(), "{cfg:?}");
        let mut rng = stream(1, 0, 0);
        let mut sink = CollectSink::default();
        let r = run_chain(&problem, &basis, &start, cfg, &mut rng, 0, 0, &mut sink);
        assert!(matches!(r, Err(ChainError::Config(_))), "{cfg:?}: {r:?}");
        assert!(sink.samples.is_empty());
    }
}
