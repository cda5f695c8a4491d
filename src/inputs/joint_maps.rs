//! The joint-reaction maps of the inputs and the one per-frame view of them
//! ([`JointMap`]) that the joint-load solutions and the reducers share.

/// Affine joint-reaction maps: reaction = f0 + G·F (F muscle tensions, N).
#[derive(Debug, Clone)]
pub struct JointMaps {
    pub names: Vec<String>,
    pub child_bodies: Vec<String>,
    /// T × J × 6 (Fx,Fy,Fz N; Mx,My,Mz N·m), on the child body, in its frame.
    pub f0: Vec<f64>,
    /// T × J × 6 × m.
    pub g: Vec<f64>,
}

/// Affine contact map of one joint at one frame over the selected muscles
/// (science.md §3): `F_j = f0 + G · (a ∘ Fmax)`, a 3-vector in N.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointMap {
    /// Joint name (used in file names and headers).
    pub name: String,
    /// Force at zero muscle force, N.
    pub f0: [f64; 3],
    /// `3 × n_muscles` row-major, N of joint force per N of muscle force.
    pub g: Vec<f64>,
}

/// A muscle spans a joint when some entry of its reaction-map column (all six
/// rows, N or N·m per N of tension) exceeds this fraction of the joint's
/// largest entry. Exported maps carry round-off of about 1e-13 N/N for
/// muscles that do not cross the joint; crossing muscles have entries of
/// order 0.01-1.
pub const SPAN_RTOL: f64 = 1e-8;

impl JointMaps {
    /// Index of joint `name`.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
    /// The 6 × m block of joint `j` at input frame `f` (row-major: Fx, Fy,
    /// Fz, Mx, My, Mz rows, one column per input muscle; m = `n_muscles`).
    pub fn g_block(&self, f: usize, j: usize, n_muscles: usize) -> &[f64] {
        let base = (f * self.names.len() + j) * 6;
        &self.g[base * n_muscles..(base + 6) * n_muscles]
    }
    /// The force at zero muscle force of joint `j` at input frame `f`, N.
    pub fn f0_force(&self, f: usize, j: usize) -> [f64; 3] {
        let base = (f * self.names.len() + j) * 6;
        [self.f0[base], self.f0[base + 1], self.f0[base + 2]]
    }
    /// The force map of joint `j` at input frame `f` over the muscles
    /// `muscle_idx` (indices into the `n_muscles` input muscles).
    pub fn frame_map(
        &self,
        f: usize,
        j: usize,
        n_muscles: usize,
        muscle_idx: &[usize],
    ) -> JointMap {
        let g6 = self.g_block(f, j, n_muscles);
        let m = muscle_idx.len();
        let mut g = vec![0.0; 3 * m];
        for r in 0..3 {
            for (c, &mi) in muscle_idx.iter().enumerate() {
                g[r * m + c] = g6[r * n_muscles + mi];
            }
        }
        JointMap {
            name: self.names[j].clone(),
            f0: self.f0_force(f, j),
            g,
        }
    }
    /// Which of `n_actuators` problem actuators span joint `j` at input
    /// frame `f`: the one rule J_Fj, J_Fmatch and the reducers use. Columns
    /// past `muscle_idx` (reserves) never span. Uses all six rows, scaled by
    /// the joint's largest entry ([`SPAN_RTOL`]).
    pub fn spans(
        &self,
        f: usize,
        j: usize,
        n_muscles: usize,
        muscle_idx: &[usize],
        n_actuators: usize,
    ) -> Vec<bool> {
        let g6 = self.g_block(f, j, n_muscles);
        let scale = g6.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let tol = SPAN_RTOL * scale;
        (0..n_actuators)
            .map(|c| {
                muscle_idx.get(c).is_some_and(|&mi| {
                    scale > 0.0 && (0..6).any(|r| g6[r * n_muscles + mi].abs() > tol)
                })
            })
            .collect()
    }
}
