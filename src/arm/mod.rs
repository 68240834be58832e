//! The two-link planar arm of Sec. V-A (eq. 44-45), pure: forward kinematics
//! of the elbow, the end point and points along the links, their Jacobians and
//! time derivatives, the inertia M(theta) and Coriolis/centrifugal vector
//! C(theta, dtheta), the state equation f(q, u) and its derivatives.
//!
//! Mass model (documented, the paper gives none): each link is a rigid body of
//! mass m_i with its centre of mass at distance c_i from its proximal joint and
//! moment of inertia I_i about that centre (link 2 carries the parts tray).
//! With
//!
//! ```text
//! a = I1 + I2 + m1 c1^2 + m2 (l1^2 + c2^2),  b = m2 l1 c2,  d = I2 + m2 c2^2
//! M(theta) = [[a + 2 b cos th2, d + b cos th2], [d + b cos th2, d]]
//! C(theta, dtheta) = b sin th2 [-(2 dth1 dth2 + dth2^2), dth1^2]
//! ```
//!
//! the dynamics are M(theta) ddtheta + C(theta, dtheta) = tau in the horizontal
//! plane (no gravity), q = (theta1, theta2, dtheta1, dtheta2), u = tau.
//! Everything here is fixed-size nalgebra and allocates nothing.

use crate::cell::Cell;
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

/// Joint state q = (theta1, theta2, dtheta1, dtheta2).
pub type State = Vector4<f64>;

/// A point on the arm: `link` 0 (base to elbow) or 1 (elbow to end point) at
/// `along_m` metres from that link's proximal joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPoint {
    /// 0 or 1.
    pub link: usize,
    /// Distance from the proximal joint, m.
    pub along_m: f64,
}

/// sin and cos of theta1 and of theta1 + theta2: all the trigonometry the
/// arm's kinematics needs at one pose, computed once and shared by the
/// positions, Jacobians and Hessians of every point (the planner evaluates
/// them for each point at each state of each iteration).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Trig {
    /// sin theta1.
    pub s1: f64,
    /// cos theta1.
    pub c1: f64,
    /// sin (theta1 + theta2).
    pub s12: f64,
    /// cos (theta1 + theta2).
    pub c12: f64,
}

impl Trig {
    /// The trigonometry of joint angles `th`.
    #[inline]
    pub fn new(th: &Vector2<f64>) -> Self {
        let (s1, c1) = sin_cos(th[0]);
        let (s12, c12) = sin_cos(th[0] + th[1]);
        Self { s1, c1, s12, c12 }
    }
}

/// sin and cos of `x` together, for the planner's inner loop: argument
/// reduction by the nearest multiple of pi/2 (Cody-Waite, pi/2 split in a
/// 33-bit head and its tail, exact for |x| < 2^20 pi/2) and the fdlibm
/// minimax kernels on [-pi/4, pi/4] (error below 1 ulp of the kernel). Both
/// results are within 2.3e-16 (absolute) of `f64::sin_cos`, measured in the
/// tests, at about a third of the instructions of glibc's `sincos` (written
/// for every argument, and restoring the rounding mode on each call). Beyond
/// |x| = 1e5 (never a joint angle) and for non-finite `x` it is
/// `f64::sin_cos`.
// The constants are fdlibm's as published (k_sin.c, k_cos.c, e_rem_pio2.c);
// their extra digits round to the same doubles.
#[allow(clippy::excessive_precision)]
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    // Head (33 bits) and tail of pi/2, as in fdlibm's __ieee754_rem_pio2.
    const PIO2_HI: f64 = 1.570_796_326_734_125_614_17;
    const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
    // False for NaN and the infinities too: one comparison.
    let reducible = x.abs() < 1e5;
    if !reducible {
        return x.sin_cos();
    }
    // Round x 2/pi to the nearest integer k by adding 1.5 2^52 (k lands
    // in the low mantissa bits; |x 2/pi| < 2^17), without a libm call.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let t = x * std::f64::consts::FRAC_2_PI + SHIFTER;
    let quadrant = t.to_bits() & 3;
    let k = t - SHIFTER;
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let z = r * r;
    // __kernel_sin (tail y = 0).
    let ps = 8.333_333_333_322_489_461_24e-3
        + z * (-1.984_126_982_985_794_931_34e-4
            + z * (2.755_731_370_707_006_767_89e-6
                + z * (-2.505_076_025_340_686_341_95e-8 + z * 1.589_690_995_211_550_102_21e-10)));
    let sr = r + z * r * (-1.666_666_666_666_663_243_48e-1 + z * ps);
    // __kernel_cos (tail y = 0).
    let pc = z
        * (4.166_666_666_666_660_190_37e-2
            + z * (-1.388_888_888_887_410_957_49e-3
                + z * (2.480_158_728_947_672_941_78e-5
                    + z * (-2.755_731_435_139_066_330_35e-7
                        + z * (2.087_572_321_298_174_827_90e-9
                            + z * -1.135_964_755_778_819_482_65e-11)))));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let cr = w + (((1.0 - w) - hz) + z * pc);
    // Quadrant k mod 4 (two's complement: -1 is 3).
    match quadrant {
        0 => (sr, cr),
        1 => (cr, -sr),
        2 => (-sr, -cr),
        _ => (-cr, sr),
    }
}

/// The checked arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    base: Vector2<f64>,
    l: [f64; 2],
    /// Inertia constants a, b, d of the module docs.
    a: f64,
    b: f64,
    d: f64,
    joint_min: [f64; 2],
    joint_max: [f64; 2],
    home: [f64; 2],
    torque_limit: [f64; 2],
}

/// Dynamics derivatives at one (q, u): the acceleration and its Jacobians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelDerivs {
    /// ddtheta = M^-1 (u - C).
    pub acc: Vector2<f64>,
    /// d ddtheta / d q (2 x 4).
    pub d_q: Matrix2x4<f64>,
    /// d ddtheta / d u = M^-1.
    pub d_u: Matrix2<f64>,
}

impl Arm {
    /// The arm of a checked cell.
    pub fn from_cell(cell: &Cell) -> Self {
        let p = &cell.params().arm;
        let (l1, l2) = (p.link_lengths_m[0], p.link_lengths_m[1]);
        let (m1, m2) = (p.link_masses_kg[0], p.link_masses_kg[1]);
        let (c1, c2) = (p.com_distances_m[0], p.com_distances_m[1]);
        let (i1, i2) = (p.link_inertias_kgm2[0], p.link_inertias_kgm2[1]);
        Self {
            base: Vector2::from(p.base_m),
            l: [l1, l2],
            a: i1 + i2 + m1 * c1 * c1 + m2 * (l1 * l1 + c2 * c2),
            b: m2 * l1 * c2,
            d: i2 + m2 * c2 * c2,
            joint_min: p.joint_min_rad,
            joint_max: p.joint_max_rad,
            home: p.home_rad,
            torque_limit: p.torque_limit_nm,
        }
    }

    /// An arm from its base, link lengths and inertia constants (a, b, d),
    /// with unlimited joints and torques (for problems given in that form).
    pub fn from_constants(base: Vector2<f64>, l: [f64; 2], abd: [f64; 3]) -> Self {
        Self {
            base,
            l,
            a: abd[0],
            b: abd[1],
            d: abd[2],
            joint_min: [f64::NEG_INFINITY; 2],
            joint_max: [f64::INFINITY; 2],
            home: [0.0; 2],
            torque_limit: [f64::INFINITY; 2],
        }
    }

    /// The inertia constants (a, b, d) of the module docs, kg m^2.
    pub fn inertia_constants(&self) -> (f64, f64, f64) {
        (self.a, self.b, self.d)
    }

    /// Link lengths, m.
    pub fn lengths(&self) -> [f64; 2] {
        self.l
    }
    /// Base position, m.
    pub fn base(&self) -> Vector2<f64> {
        self.base
    }
    /// Outer reach l1 + l2 and inner reach |l1 - l2|, m.
    pub fn reach(&self) -> (f64, f64) {
        (self.l[0] + self.l[1], (self.l[0] - self.l[1]).abs())
    }
    /// Joint limits (min, max), rad.
    pub fn joint_limits(&self) -> ([f64; 2], [f64; 2]) {
        (self.joint_min, self.joint_max)
    }
    /// Home pose, rad.
    pub fn home(&self) -> Vector2<f64> {
        Vector2::from(self.home)
    }
    /// Motor torque limits, N m.
    pub fn torque_limit(&self) -> Vector2<f64> {
        Vector2::from(self.torque_limit)
    }

    /// Whether a Cartesian point lies in the annular workspace.
    pub fn reachable(&self, p: &Vector2<f64>) -> bool {
        let (outer, inner) = self.reach();
        let r = (p - self.base).norm();
        r <= outer && r >= inner
    }

    /// Elbow position.
    pub fn elbow(&self, th: &Vector2<f64>) -> Vector2<f64> {
        let (s1, c1) = sin_cos(th[0]);
        self.base + self.l[0] * Vector2::new(c1, s1)
    }

    /// End-point position.
    pub fn end_point(&self, th: &Vector2<f64>) -> Vector2<f64> {
        let (s12, c12) = sin_cos(th[0] + th[1]);
        self.elbow(th) + self.l[1] * Vector2::new(c12, s12)
    }

    /// End-point position at a joint state.
    pub fn end_point_at(&self, q: &State) -> Vector2<f64> {
        self.end_point(&Vector2::new(q[0], q[1]))
    }

    /// End-point speed at a joint state, m/s.
    pub fn end_speed_at(&self, q: &State) -> f64 {
        (self.jacobian(&Vector2::new(q[0], q[1])) * Vector2::new(q[2], q[3])).norm()
    }

    /// Position of a point on the arm.
    pub fn point(&self, th: &Vector2<f64>, p: LinkPoint) -> Vector2<f64> {
        self.point_at(&Trig::new(th), p)
    }

    /// Position of a point on the arm, from the joint angles' [`Trig`].
    #[inline]
    pub fn point_at(&self, t: &Trig, p: LinkPoint) -> Vector2<f64> {
        let elbow_dir = Vector2::new(t.c1, t.s1);
        if p.link == 0 {
            self.base + p.along_m * elbow_dir
        } else {
            self.base + self.l[0] * elbow_dir + p.along_m * Vector2::new(t.c12, t.s12)
        }
    }

    /// Jacobian d point / d theta of a point on the arm.
    pub fn point_jacobian(&self, th: &Vector2<f64>, p: LinkPoint) -> Matrix2<f64> {
        self.point_jacobian_at(&Trig::new(th), p)
    }

    /// [`Self::point_jacobian`] from the joint angles' [`Trig`].
    #[inline]
    pub fn point_jacobian_at(&self, t: &Trig, p: LinkPoint) -> Matrix2<f64> {
        let (s1, c1) = (t.s1, t.c1);
        if p.link == 0 {
            Matrix2::new(-p.along_m * s1, 0.0, p.along_m * c1, 0.0)
        } else {
            let (s12, c12) = (t.s12, t.c12);
            let a = p.along_m;
            Matrix2::new(
                -self.l[0] * s1 - a * s12,
                -a * s12,
                self.l[0] * c1 + a * c12,
                a * c12,
            )
        }
    }

    /// Second derivatives of a point's x and y with respect to theta.
    pub fn point_hessians(&self, th: &Vector2<f64>, p: LinkPoint) -> (Matrix2<f64>, Matrix2<f64>) {
        self.point_hessians_at(&Trig::new(th), p)
    }

    /// [`Self::point_hessians`] from the joint angles' [`Trig`].
    #[inline]
    pub fn point_hessians_at(&self, t: &Trig, p: LinkPoint) -> (Matrix2<f64>, Matrix2<f64>) {
        let (s1, c1) = (t.s1, t.c1);
        let a = p.along_m;
        if p.link == 0 {
            (
                Matrix2::new(-a * c1, 0.0, 0.0, 0.0),
                Matrix2::new(-a * s1, 0.0, 0.0, 0.0),
            )
        } else {
            let (s12, c12) = (t.s12, t.c12);
            let l1 = self.l[0];
            (
                Matrix2::new(-l1 * c1 - a * c12, -a * c12, -a * c12, -a * c12),
                Matrix2::new(-l1 * s1 - a * s12, -a * s12, -a * s12, -a * s12),
            )
        }
    }

    /// Hessians with respect to q of the four components of K(q) (end-point
    /// position x, y and velocity x, y).
    pub fn end_state_hessians(&self, q: &State) -> [Matrix4<f64>; 4] {
        let th = Vector2::new(q[0], q[1]);
        let (hx, hy) = self.point_hessians(&th, self.end_link_point());
        let (s1, c1) = sin_cos(th[0]);
        let (s12, c12) = sin_cos(th[0] + th[1]);
        let (l1, l2) = (self.l[0], self.l[1]);
        let (d1, sig) = (q[2], q[2] + q[3]);
        let mut out = [Matrix4::zeros(); 4];
        out[0].fixed_view_mut::<2, 2>(0, 0).copy_from(&hx);
        out[1].fixed_view_mut::<2, 2>(0, 0).copy_from(&hy);
        // v_x = -l1 s1 dth1 - l2 s12 (dth1 + dth2)
        let vx_tt = Matrix2::new(
            l1 * s1 * d1 + l2 * s12 * sig,
            l2 * s12 * sig,
            l2 * s12 * sig,
            l2 * s12 * sig,
        );
        let vx_td = Matrix2::new(-l1 * c1 - l2 * c12, -l2 * c12, -l2 * c12, -l2 * c12);
        // v_y = l1 c1 dth1 + l2 c12 (dth1 + dth2)
        let vy_tt = Matrix2::new(
            -l1 * c1 * d1 - l2 * c12 * sig,
            -l2 * c12 * sig,
            -l2 * c12 * sig,
            -l2 * c12 * sig,
        );
        let vy_td = Matrix2::new(-l1 * s1 - l2 * s12, -l2 * s12, -l2 * s12, -l2 * s12);
        for (i, tt, td) in [(2, vx_tt, vx_td), (3, vy_tt, vy_td)] {
            let h = &mut out[i];
            h.fixed_view_mut::<2, 2>(0, 0).copy_from(&tt);
            h.fixed_view_mut::<2, 2>(0, 2).copy_from(&td);
            h.fixed_view_mut::<2, 2>(2, 0).copy_from(&td.transpose());
        }
        out
    }

    /// The end point as a [`LinkPoint`].
    pub fn end_link_point(&self) -> LinkPoint {
        LinkPoint {
            link: 1,
            along_m: self.l[1],
        }
    }

    /// The elbow as a [`LinkPoint`].
    pub fn elbow_link_point(&self) -> LinkPoint {
        LinkPoint {
            link: 0,
            along_m: self.l[0],
        }
    }

    /// End-point Jacobian J(theta).
    pub fn jacobian(&self, th: &Vector2<f64>) -> Matrix2<f64> {
        self.point_jacobian(th, self.end_link_point())
    }

    /// dJ/dt = dJ/dth1 dth1 + dJ/dth2 dth2 for the end point.
    pub fn jacobian_dot(&self, th: &Vector2<f64>, dth: &Vector2<f64>) -> Matrix2<f64> {
        let (dj1, dj2) = self.jacobian_partials(th);
        dj1 * dth[0] + dj2 * dth[1]
    }

    /// dJ/dtheta1 and dJ/dtheta2 of the end-point Jacobian.
    pub fn jacobian_partials(&self, th: &Vector2<f64>) -> (Matrix2<f64>, Matrix2<f64>) {
        let (s1, c1) = sin_cos(th[0]);
        let (s12, c12) = sin_cos(th[0] + th[1]);
        let (l1, l2) = (self.l[0], self.l[1]);
        let dj1 = Matrix2::new(
            -l1 * c1 - l2 * c12,
            -l2 * c12,
            -l1 * s1 - l2 * s12,
            -l2 * s12,
        );
        let dj2 = Matrix2::new(-l2 * c12, -l2 * c12, -l2 * s12, -l2 * s12);
        (dj1, dj2)
    }

    /// End-point state K(q) = (position, velocity) and its Jacobian dK/dq.
    pub fn end_state(&self, q: &State) -> (Vector4<f64>, Matrix4<f64>) {
        let th = q.fixed_rows::<2>(0).into_owned();
        let dth = q.fixed_rows::<2>(2).into_owned();
        let p = self.end_point(&th);
        let j = self.jacobian(&th);
        let v = j * dth;
        let (dj1, dj2) = self.jacobian_partials(&th);
        let mut dk = Matrix4::zeros();
        dk.fixed_view_mut::<2, 2>(0, 0).copy_from(&j);
        dk.fixed_view_mut::<2, 1>(2, 0).copy_from(&(dj1 * dth));
        dk.fixed_view_mut::<2, 1>(2, 1).copy_from(&(dj2 * dth));
        dk.fixed_view_mut::<2, 2>(2, 2).copy_from(&j);
        (Vector4::new(p.x, p.y, v.x, v.y), dk)
    }

    /// Inertia M(theta), symmetric positive definite.
    pub fn mass(&self, th: &Vector2<f64>) -> Matrix2<f64> {
        self.mass_c2(sin_cos(th[1]).1)
    }

    /// M from cos theta2.
    #[inline]
    fn mass_c2(&self, c2: f64) -> Matrix2<f64> {
        let m12 = self.d + self.b * c2;
        Matrix2::new(self.a + 2.0 * self.b * c2, m12, m12, self.d)
    }

    /// Coriolis and centrifugal vector C(theta, dtheta).
    pub fn coriolis(&self, th: &Vector2<f64>, dth: &Vector2<f64>) -> Vector2<f64> {
        self.coriolis_s2(sin_cos(th[1]).0, dth)
    }

    /// C from sin theta2.
    #[inline]
    fn coriolis_s2(&self, s2: f64, dth: &Vector2<f64>) -> Vector2<f64> {
        let h = self.b * s2;
        Vector2::new(
            -h * (2.0 * dth[0] * dth[1] + dth[1] * dth[1]),
            h * dth[0] * dth[0],
        )
    }

    /// Kinetic energy 1/2 dtheta^T M dtheta.
    pub fn kinetic_energy(&self, q: &State) -> f64 {
        let th = Vector2::new(q[0], q[1]);
        let dth = Vector2::new(q[2], q[3]);
        0.5 * (dth.transpose() * self.mass(&th) * dth)[0]
    }

    /// M^-1 by the closed form of a 2 x 2 (M is SPD: det > 0 for every theta).
    #[inline]
    fn mass_inverse_c2(&self, c2: f64) -> Matrix2<f64> {
        let m = self.mass_c2(c2);
        let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
        Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det
    }

    /// Joint acceleration M^-1 (u - C) (eq. 44 solved for ddtheta).
    pub fn acceleration(&self, q: &State, u: &Vector2<f64>) -> Vector2<f64> {
        let th = Vector2::new(q[0], q[1]);
        let dth = Vector2::new(q[2], q[3]);
        let (s2, c2) = sin_cos(th[1]);
        self.mass_inverse_c2(c2) * (u - self.coriolis_s2(s2, &dth))
    }

    /// Torque that produces acceleration `acc` at state `q` (inverse dynamics).
    pub fn inverse_dynamics(&self, q: &State, acc: &Vector2<f64>) -> Vector2<f64> {
        let th = Vector2::new(q[0], q[1]);
        let dth = Vector2::new(q[2], q[3]);
        let (s2, c2) = sin_cos(th[1]);
        self.mass_c2(c2) * acc + self.coriolis_s2(s2, &dth)
    }

    /// The state equation f(q, u) of eq. 45.
    pub fn f(&self, q: &State, u: &Vector2<f64>) -> State {
        let a = self.acceleration(q, u);
        Vector4::new(q[2], q[3], a.x, a.y)
    }

    /// The acceleration and its derivatives with respect to q and u.
    pub fn accel_derivs(&self, q: &State, u: &Vector2<f64>) -> AccelDerivs {
        let th = Vector2::new(q[0], q[1]);
        let (dth1, dth2) = (q[2], q[3]);
        let (s2, c2) = sin_cos(th[1]);
        let minv = self.mass_inverse_c2(c2);
        let h = self.b * s2;
        let cor = Vector2::new(-h * (2.0 * dth1 * dth2 + dth2 * dth2), h * dth1 * dth1);
        let acc = minv * (u - cor);
        // dM/dth2 and dC/dth2 (nothing depends on th1).
        let dm2 = Matrix2::new(-2.0 * self.b * s2, -self.b * s2, -self.b * s2, 0.0);
        let dc2 = Vector2::new(
            -self.b * c2 * (2.0 * dth1 * dth2 + dth2 * dth2),
            self.b * c2 * dth1 * dth1,
        );
        let da_dth2 = -minv * (dm2 * acc + dc2);
        // dC/d dtheta.
        let dc_ddth = Matrix2::new(
            -2.0 * h * dth2,
            -2.0 * h * (dth1 + dth2),
            2.0 * h * dth1,
            0.0,
        );
        let da_ddth = -minv * dc_ddth;
        let mut d_q = Matrix2x4::zeros();
        d_q.fixed_view_mut::<2, 1>(0, 1).copy_from(&da_dth2);
        d_q.fixed_view_mut::<2, 2>(0, 2).copy_from(&da_ddth);
        AccelDerivs {
            acc,
            d_q,
            d_u: minv,
        }
    }

    /// One explicit Euler step of eq. 36, q + f(q, u) dt, with its Jacobians
    /// A = I + dt df/dq and B = dt df/du.
    pub fn euler_step(
        &self,
        q: &State,
        u: &Vector2<f64>,
        dt: f64,
    ) -> (State, Matrix4<f64>, Matrix4x2<f64>, AccelDerivs) {
        let ad = self.accel_derivs(q, u);
        let next = q + dt * Vector4::new(q[2], q[3], ad.acc.x, ad.acc.y);
        let mut a = Matrix4::identity();
        a[(0, 2)] += dt;
        a[(1, 3)] += dt;
        let mut lower = a.fixed_view_mut::<2, 4>(2, 0);
        lower += dt * ad.d_q;
        let mut b = Matrix4x2::zeros();
        b.fixed_view_mut::<2, 2>(2, 0).copy_from(&(dt * ad.d_u));
        (next, a, b, ad)
    }

    /// One classical Runge-Kutta step of the continuous dynamics (for simulation).
    pub fn rk4_step(&self, q: &State, u: &Vector2<f64>, dt: f64) -> State {
        let k1 = self.f(q, u);
        let k2 = self.f(&(q + 0.5 * dt * k1), u);
        let k3 = self.f(&(q + 0.5 * dt * k2), u);
        let k4 = self.f(&(q + dt * k3), u);
        q + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    }

    /// Inverse kinematics of the end point for a given elbow sign (+1 or -1);
    /// None outside the workspace.
    pub fn inverse_kinematics(&self, p: &Vector2<f64>, elbow_sign: f64) -> Option<Vector2<f64>> {
        let r = p - self.base;
        let (l1, l2) = (self.l[0], self.l[1]);
        let c2 = (r.norm_squared() - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0..=1.0).contains(&c2) {
            return None;
        }
        let th2 = elbow_sign.signum() * c2.acos();
        let th1 = r.y.atan2(r.x) - (l2 * th2.sin()).atan2(l1 + l2 * th2.cos());
        Some(Vector2::new(th1, th2))
    }

    /// Whether a joint vector is within the joint limits.
    pub fn within_limits(&self, th: &Vector2<f64>) -> bool {
        (0..2).all(|i| th[i] >= self.joint_min[i] && th[i] <= self.joint_max[i])
    }

    /// Every joint vector within the joint limits that puts the end point at
    /// `p`: both elbow signs, each joint angle also shifted by whole turns
    /// (a joint whose range spans more than one turn, or an angle just past
    /// +pi that is reachable at -pi + epsilon, has more than one). At most
    /// [`MAX_IK`] solutions, elbow sign +1 first. No allocation: the basin
    /// guard asks for them at every solve.
    pub fn ik_within_limits(&self, p: &Vector2<f64>) -> IkSolutions {
        let mut out = IkSolutions {
            sols: [Vector2::zeros(); MAX_IK],
            n: 0,
        };
        let tau = std::f64::consts::TAU;
        for s in [1.0, -1.0] {
            let Some(th) = self.inverse_kinematics(p, s) else {
                continue;
            };
            for k1 in -1..=1 {
                for k2 in -1..=1 {
                    let c = Vector2::new(th[0] + k1 as f64 * tau, th[1] + k2 as f64 * tau);
                    let dup = out.as_slice().iter().any(|o| (o - c).norm() < 1e-9);
                    if self.within_limits(&c) && !dup && out.n < MAX_IK {
                        out.sols[out.n] = c;
                        out.n += 1;
                    }
                }
            }
        }
        out
    }

    /// The shortest time, s, in which the arm can move from the state `q` to
    /// rest at the joint vector `goal`, each joint on its own time-optimal
    /// profile under |speed| <= `vmax` and |acceleration| <= `amax` (the
    /// planner's Table II limits), the slower joint setting the time. A lower
    /// bound of any real movement: it ignores the coupling of the dynamics,
    /// the torque limits and the worker.
    pub fn min_motion_time(
        &self,
        q: &State,
        goal: &Vector2<f64>,
        vmax: [f64; 2],
        amax: [f64; 2],
    ) -> f64 {
        (0..2)
            .map(|j| joint_min_time(goal[j] - q[j], q[2 + j], vmax[j], amax[j]))
            .fold(0.0, f64::max)
    }

    /// [`Self::min_motion_time`] to the nearest (in that time) of the
    /// inverse-kinematics solutions of `p` within the joint limits, with the
    /// solution; None when `p` has none.
    pub fn min_motion_to(
        &self,
        q: &State,
        p: &Vector2<f64>,
        vmax: [f64; 2],
        amax: [f64; 2],
    ) -> Option<(f64, Vector2<f64>)> {
        self.ik_within_limits(p)
            .as_slice()
            .iter()
            .map(|&g| (self.min_motion_time(q, &g, vmax, amax), g))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }
}

/// Most inverse-kinematics solutions [`Arm::ik_within_limits`] returns.
pub const MAX_IK: usize = 8;

/// The solutions [`Arm::ik_within_limits`] found, in a fixed array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolutions {
    sols: [Vector2<f64>; MAX_IK],
    n: usize,
}

impl IkSolutions {
    /// The solutions found.
    pub fn as_slice(&self) -> &[Vector2<f64>] {
        &self.sols[..self.n]
    }
}

/// The time-optimal rest-to-rest (from speed `v0`) move of one joint by
/// `delta`, s, with |v| <= `vmax`, |a| <= `amax`: bang-bang, with a cruise at
/// `vmax` when the peak would exceed it; moving the wrong way (or too fast to
/// stop in time) first brakes to rest.
fn joint_min_time(delta: f64, v0: f64, vmax: f64, amax: f64) -> f64 {
    if !(vmax > 0.0 && amax > 0.0 && delta.is_finite() && v0.is_finite()) {
        return f64::INFINITY;
    }
    // Work in the frame where the move is forwards.
    let (d, v) = if delta >= 0.0 {
        (delta, v0)
    } else {
        (-delta, -v0)
    };
    let v = v.clamp(-vmax, vmax);
    let stop = v * v.abs() / (2.0 * amax);
    if v > 0.0 && stop > d {
        // Too fast to stop at the goal: brake to rest past it, come back.
        return v / amax + joint_min_time(stop - d, 0.0, vmax, amax);
    }
    // Accelerate from v to the peak, decelerate to rest:
    // (vp^2 - v^2) / 2a + vp^2 / 2a = d.
    let vp = (amax * d + 0.5 * v * v).sqrt();
    if vp <= vmax {
        (vp - v) / amax + vp / amax
    } else {
        let ramp = (vmax * vmax - v * v) / (2.0 * amax) + vmax * vmax / (2.0 * amax);
        (vmax - v) / amax + vmax / amax + (d - ramp) / vmax
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::CellParams;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn arm() -> Arm {
        Arm::from_cell(&CellParams::default().check().expect("cell"))
    }

    fn sin_cos_error(x: f64) -> f64 {
        let (s, c) = sin_cos(x);
        let (s0, c0) = x.sin_cos();
        (s - s0).abs().max((c - c0).abs())
    }

    #[test]
    fn sin_cos_matches_libm_to_two_ulp_of_one() {
        // Dense over the joint range and beyond, and at the reduction's
        // quadrant boundaries (odd multiples of pi/4) and zeros (multiples
        // of pi/2), where a bad reduction shows first.
        let mut worst: f64 = 0.0;
        for i in -400_000..=400_000 {
            worst = worst.max(sin_cos_error(f64::from(i) * 2.5e-5));
        }
        for m in -64..=64 {
            let c = f64::from(m) * PI / 4.0;
            for e in [0.0, 1e-300, 1e-17, 1e-12, 1e-8, 1e-4] {
                worst = worst.max(sin_cos_error(c + e)).max(sin_cos_error(c - e));
            }
        }
        assert!(worst <= 2.3e-16, "worst absolute error {worst:e}");
        // Exact at zero, odd, and the fallbacks.
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert_eq!(sin_cos(-0.3).0, -sin_cos(0.3).0);
        assert_eq!(sin_cos(-0.3).1, sin_cos(0.3).1);
        assert_eq!(sin_cos(3e5), 3e5f64.sin_cos());
        assert!(sin_cos(f64::NAN).0.is_nan() && sin_cos(f64::INFINITY).1.is_nan());
    }

    proptest! {
        #[test]
        fn sin_cos_matches_libm_everywhere_it_reduces(x in -1e5f64..1e5) {
            prop_assert!(sin_cos_error(x) <= 2.3e-16, "x = {x}: {:e}", sin_cos_error(x));
        }
    }

    #[test]
    fn forward_kinematics_by_hand() {
        let a = arm();
        // l1 = 0.6, l2 = 0.5, base at the origin.
        let p = a.end_point(&Vector2::new(0.0, 0.0));
        assert!((p - Vector2::new(1.1, 0.0)).norm() < 1e-15);
        let p = a.end_point(&Vector2::new(PI / 2.0, 0.0));
        assert!((p - Vector2::new(0.0, 1.1)).norm() < 1e-15);
        let e = a.elbow(&Vector2::new(PI / 2.0, 0.0));
        assert!((e - Vector2::new(0.0, 0.6)).norm() < 1e-15);
        // Elbow bent 90 degrees: end point at (0.6, 0.5).
        let p = a.end_point(&Vector2::new(0.0, PI / 2.0));
        assert!((p - Vector2::new(0.6, 0.5)).norm() < 1e-15);
        // Home (-pi/2, pi/2): elbow (0, -0.6), end (0.5, -0.6).
        let p = a.end_point(&a.home());
        assert!((p - Vector2::new(0.5, -0.6)).norm() < 1e-15);
        // J at (0, 0): [[0, 0], [1.1, 0.5]].
        let j = a.jacobian(&Vector2::zeros());
        assert!((j - Matrix2::new(0.0, 0.0, 1.1, 0.5)).norm() < 1e-15);
    }

    #[test]
    fn inertia_by_hand() {
        let a = arm();
        // Defaults: m = (5, 3), l = (0.6, 0.5), c = l/2, I = m l^2 / 12.
        // a = 0.15 + 0.0625 + 5*0.09 + 3*(0.36 + 0.0625) = 1.93, b = 3*0.6*0.25 = 0.45,
        // d = 0.0625 + 3*0.0625 = 0.25.
        let m = a.mass(&Vector2::new(0.3, 0.0));
        assert!((m - Matrix2::new(2.83, 0.70, 0.70, 0.25)).norm() < 1e-12);
        let m = a.mass(&Vector2::new(0.3, PI / 2.0));
        assert!((m - Matrix2::new(1.93, 0.25, 0.25, 0.25)).norm() < 1e-12);
    }

    #[test]
    fn inverse_kinematics_round_trips() {
        let a = arm();
        let p = Vector2::new(0.6, 0.45);
        for s in [1.0, -1.0] {
            let th = a.inverse_kinematics(&p, s).expect("reachable");
            assert!((a.end_point(&th) - p).norm() < 1e-12);
            assert_eq!(th[1].signum(), s);
        }
        assert!(a.inverse_kinematics(&Vector2::new(1.2, 0.0), 1.0).is_none());
    }

    #[test]
    fn ik_within_limits_finds_the_solution_past_pi_at_minus_pi() {
        let a = arm();
        // Task 2's delivery target: the elbow-down solution's theta1 is
        // 3.208 rad > pi, reachable as 3.208 - 2 pi = -3.075 within [-pi, pi].
        let p = Vector2::new(-0.7, 0.45);
        let raw = a.inverse_kinematics(&p, -1.0).expect("reachable");
        assert!(raw[0] > PI && !a.within_limits(&raw));
        let sols = a.ik_within_limits(&p);
        let sols = sols.as_slice();
        assert_eq!(sols.len(), 2, "{sols:?}");
        assert!(sols
            .iter()
            .any(|s| (s[0] - (raw[0] - 2.0 * PI)).abs() < 1e-12));
        for s in sols {
            assert!(a.within_limits(s));
            assert!((a.end_point(s) - p).norm() < 1e-12);
        }
    }

    #[test]
    fn min_motion_time_by_hand() {
        let (v, acc) = ([PI; 2], [PI; 2]);
        // From rest by 1 rad at pi rad/s^2: peak sqrt(pi) < pi, t = 2 sqrt(1/pi).
        assert!((joint_min_time(1.0, 0.0, PI, PI) - 2.0 / PI.sqrt()).abs() < 1e-12);
        // By 4 rad: accelerate 1 s to pi (pi/2 rad), cruise, brake 1 s (pi/2 rad).
        let cruise = (4.0 - PI) / PI;
        assert!((joint_min_time(-4.0, 0.0, PI, PI) - (2.0 + cruise)).abs() < 1e-12);
        // Moving at 1 rad/s towards a goal 0.1 rad away: stopping takes
        // 1/(2 pi) = 0.159 rad, so brake (1/pi s) and come back 0.059 rad.
        let back = 1.0 / (2.0 * PI) - 0.1;
        let want = 1.0 / PI + 2.0 * (back / PI).sqrt();
        assert!((joint_min_time(0.1, 1.0, PI, PI) - want).abs() < 1e-12);
        // Moving away at 1 rad/s from a goal 1 rad behind: the same formula
        // with v = -1 (brake through zero, then on).
        let vp = (PI * 1.0 + 0.5f64).sqrt();
        assert!((joint_min_time(1.0, -1.0, PI, PI) - ((vp + 1.0) / PI + vp / PI)).abs() < 1e-12);
        // The slower joint sets the time; the nearer solution is chosen.
        let a = arm();
        let q = State::new(-1.0, 0.5, 0.0, 0.0);
        let g = Vector2::new(0.0, 0.0);
        assert!((a.min_motion_time(&q, &g, v, acc) - 2.0 / PI.sqrt()).abs() < 1e-12);
        let p = a.end_point(&Vector2::new(-0.9, 0.6));
        let (t, sol) = a.min_motion_to(&q, &p, v, acc).expect("reachable");
        assert!((sol - Vector2::new(-0.9, 0.6)).norm() < 1e-9, "{sol:?}");
        assert!((t - 2.0 * (0.1 / PI).sqrt()).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn min_motion_time_is_a_lower_bound_of_a_bang_bang_rollout(
            delta in -5.0f64..5.0, v0 in -3.0f64..3.0,
        ) {
            // Integrate the profile's own rule (accelerate while the stop
            // distance is short of the goal, then brake) at 1 ms: it arrives
            // no sooner than the closed form.
            let (vmax, amax, h) = (PI, PI, 1e-4);
            let t_star = joint_min_time(delta, v0, vmax, amax);
            let (mut x, mut v, mut t) = (0.0f64, v0, 0.0);
            while ((delta - x).abs() > 1e-3 || v.abs() > 1e-2) && t < 20.0 {
                let e = delta - x;
                let stop = v * v.abs() / (2.0 * amax);
                let a = if (e - stop).abs() < 1e-6 { -v.signum() * amax } else if e > stop { amax } else { -amax };
                v = (v + a * h).clamp(-vmax, vmax);
                x += v * h;
                t += h;
            }
            // The rollout stops inside the tolerance (1e-3 rad, 1e-2 rad/s),
            // the bound is to the goal itself: from inside the tolerance the
            // goal is at most a stop and a rest-to-rest move of 1e-3 rad
            // away, 2 sqrt(1e-3 / amax) + 1e-2 / amax = 0.039 s (a rollout
            // that brakes to rest 1 mrad past the goal ends that much before
            // the bound: delta 0.6278, v0 1.9877 ends at 0.630 s, the bound
            // 0.669 s).
            let reach = 2.0 * (1e-3 / amax).sqrt() + 1e-2 / amax;
            prop_assert!(t + reach >= t_star - 0.02, "rollout {t} s < bound {t_star} s");
            prop_assert!(t <= t_star + 0.2, "rollout {t} s far above {t_star} s");
        }
    }

    #[test]
    fn unforced_motion_conserves_energy() {
        // RK4 at 1 ms: drift O(dt^4); explicit Euler at 30 ms drifts O(dt).
        let a = arm();
        let q0 = State::new(0.2, 1.0, 1.5, -2.0);
        let e0 = a.kinetic_energy(&q0);
        let mut q = q0;
        for _ in 0..2000 {
            q = a.rk4_step(&q, &Vector2::zeros(), 1e-3);
        }
        let drift = (a.kinetic_energy(&q) - e0).abs() / e0;
        assert!(drift < 1e-9, "RK4 energy drift {drift}");
        let mut q = q0;
        for _ in 0..10 {
            q = a.euler_step(&q, &Vector2::zeros(), 0.03).0;
        }
        let drift_euler = (a.kinetic_energy(&q) - e0).abs() / e0;
        assert!(drift_euler > drift, "Euler drifts more than RK4");
        assert!(
            drift_euler < 0.5,
            "Euler drift {drift_euler} within its O(dt) bound"
        );
    }

    fn fd_state(f: impl Fn(&State) -> Vector4<f64>, q: &State) -> Matrix4<f64> {
        let mut j = Matrix4::zeros();
        for i in 0..4 {
            let h = 1e-6;
            let mut p = *q;
            p[i] += h;
            let mut m = *q;
            m[i] -= h;
            j.set_column(i, &((f(&p) - f(&m)) / (2.0 * h)));
        }
        j
    }

    proptest! {
        #[test]
        fn mass_is_spd(t1 in -PI..PI, t2 in -PI..PI) {
            let m = arm().mass(&Vector2::new(t1, t2));
            prop_assert!((m - m.transpose()).norm() == 0.0);
            prop_assert!(m[(0, 0)] > 0.0);
            prop_assert!(m.determinant() > 0.0);
        }

        #[test]
        fn power_balance(t1 in -PI..PI, t2 in -PI..PI, d1 in -3.0..3.0f64, d2 in -3.0..3.0f64,
                         u1 in -10.0..10.0f64, u2 in -10.0..10.0f64) {
            // dE/dt = dtheta^T tau for M ddtheta + C = tau (no dissipation).
            let a = arm();
            let q = State::new(t1, t2, d1, d2);
            let u = Vector2::new(u1, u2);
            let h = 1e-6;
            let de = (a.kinetic_energy(&(q + h * a.f(&q, &u)))
                - a.kinetic_energy(&(q - h * a.f(&q, &u)))) / (2.0 * h);
            let p = d1 * u1 + d2 * u2;
            prop_assert!((de - p).abs() < 1e-6 * (1.0 + p.abs()), "{de} vs {p}");
        }

        #[test]
        fn derivatives_match_finite_differences(t1 in -PI..PI, t2 in -PI..PI,
                d1 in -3.0..3.0f64, d2 in -3.0..3.0f64, u1 in -10.0..10.0f64, u2 in -10.0..10.0f64) {
            let a = arm();
            let q = State::new(t1, t2, d1, d2);
            let u = Vector2::new(u1, u2);
            let dt = 0.03;
            let (_, am, bm, ad) = a.euler_step(&q, &u, dt);
            let fd_a = fd_state(|x| a.euler_step(x, &u, dt).0, &q);
            prop_assert!((am - fd_a).norm() < 1e-6, "A {am} vs {fd_a}");
            for j in 0..2 {
                let h = 1e-6;
                let mut up = u; up[j] += h;
                let mut um = u; um[j] -= h;
                let col = (a.euler_step(&q, &up, dt).0 - a.euler_step(&q, &um, dt).0) / (2.0 * h);
                prop_assert!((bm.column(j) - col).norm() < 1e-7);
                let cola = (a.acceleration(&q, &up) - a.acceleration(&q, &um)) / (2.0 * h);
                prop_assert!((ad.d_u.column(j) - cola).norm() < 1e-6);
            }
            // End-point state Jacobian.
            let (_, dk) = a.end_state(&q);
            let fd_k = fd_state(|x| a.end_state(x).0, &q);
            prop_assert!((dk - fd_k).norm() < 1e-6, "dK {dk} vs {fd_k}");
            // Link-point Jacobians.
            for p in [LinkPoint { link: 0, along_m: 0.4 }, LinkPoint { link: 1, along_m: 0.2 }] {
                let th = Vector2::new(t1, t2);
                let jp = a.point_jacobian(&th, p);
                for j in 0..2 {
                    let h = 1e-6;
                    let mut tp = th; tp[j] += h;
                    let mut tm = th; tm[j] -= h;
                    let col = (a.point(&tp, p) - a.point(&tm, p)) / (2.0 * h);
                    prop_assert!((jp.column(j) - col).norm() < 1e-7);
                }
            }
            // Second derivatives: the end-state Hessians against FD of dK/dq.
            let hs = a.end_state_hessians(&q);
            for i in 0..4 {
                let h = 1e-6;
                let mut qp = q; qp[i] += h;
                let mut qm = q; qm[i] -= h;
                let col = (a.end_state(&qp).1 - a.end_state(&qm).1) / (2.0 * h);
                for c in 0..4 {
                    for r in 0..4 {
                        prop_assert!((hs[c][(r, i)] - col[(c, r)]).abs() < 1e-6,
                            "d2K{c}/dq{r}dq{i}: {} vs {}", hs[c][(r, i)], col[(c, r)]);
                    }
                }
            }
            for p in [LinkPoint { link: 0, along_m: 0.4 }, LinkPoint { link: 1, along_m: 0.2 }] {
                let th = Vector2::new(t1, t2);
                let (hx, hy) = a.point_hessians(&th, p);
                for j in 0..2 {
                    let h = 1e-6;
                    let mut tp = th; tp[j] += h;
                    let mut tm = th; tm[j] -= h;
                    let dj = (a.point_jacobian(&tp, p) - a.point_jacobian(&tm, p)) / (2.0 * h);
                    for r in 0..2 {
                        prop_assert!((hx[(r, j)] - dj[(0, r)]).abs() < 1e-7);
                        prop_assert!((hy[(r, j)] - dj[(1, r)]).abs() < 1e-7);
                    }
                }
            }
            // Inverse dynamics inverts the forward dynamics.
            let acc = a.acceleration(&q, &u);
            prop_assert!((a.inverse_dynamics(&q, &acc) - u).norm() < 1e-9);
        }
    }
}
