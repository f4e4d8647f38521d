//! Small rigid-body helpers on MuJoCo's conventions (quaternions w, x, y, z).

pub type Vec3 = [f64; 3];
pub type Quat = [f64; 4];

pub fn quat_mul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

pub fn quat_normalize(q: Quat) -> Quat {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n < 1e-12 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }
}

/// Quaternion of a rotation by the axis-angle vector `v` (radians).
pub fn quat_from_rotvec(v: Vec3) -> Quat {
    let angle = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if angle < 1e-12 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let s = (angle / 2.0).sin() / angle;
    [(angle / 2.0).cos(), v[0] * s, v[1] * s, v[2] * s]
}

pub fn quat_conj(q: Quat) -> Quat {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Axis-angle vector of a unit quaternion (the shorter way round).
pub fn rotvec_of(q: Quat) -> Vec3 {
    let q = if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(q[0]);
    [q[1] / s * angle, q[2] / s * angle, q[3] / s * angle]
}

/// Rotation about the world z axis.
pub fn quat_from_yaw(yaw: f64) -> Quat {
    [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

/// Yaw (rotation about world z) of the body x axis of `q`.
pub fn yaw_of(q: Quat) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Wraps an angle into (-period/2, period/2].
pub fn wrap(angle: f64, period: f64) -> f64 {
    let a = angle.rem_euclid(period);
    if a > period / 2.0 { a - period } else { a }
}

/// Quaternion of a row-major 3x3 rotation matrix (Shepperd's method).
pub fn quat_from_mat(m: &[f64; 9]) -> Quat {
    let (m00, m01, m02, m10, m11, m12, m20, m21, m22) =
        (m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
    let trace = m00 + m11 + m22;
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s]
    };
    quat_normalize(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_round_trip_and_wrap() {
        for yaw in [-3.0, -1.0, 0.0, 0.4, 2.5] {
            assert!((yaw_of(quat_from_yaw(yaw)) - yaw).abs() < 1e-12);
        }
        let q = quat_mul(quat_from_yaw(0.3), quat_from_rotvec([0.0, 0.0, 0.2]));
        assert!((yaw_of(q) - 0.5).abs() < 1e-12);
        assert!((wrap(3.0, std::f64::consts::PI) - (3.0 - std::f64::consts::PI)).abs() < 1e-12);
        assert!((wrap(-0.2, 1.0) + 0.2).abs() < 1e-12);
    }

    #[test]
    fn rotvec_inverts_quat_from_rotvec() {
        for v in [[0.1, -0.2, 0.3], [0.0, 0.0, -1.0], [2.0, 0.5, 0.0]] {
            let back = rotvec_of(quat_from_rotvec(v));
            for i in 0..3 {
                assert!((back[i] - v[i]).abs() < 1e-9, "{v:?} -> {back:?}");
            }
        }
        let q = quat_from_yaw(0.7);
        assert!(
            rotvec_of(quat_mul(q, quat_conj(q)))
                .iter()
                .all(|x| x.abs() < 1e-12)
        );
    }

    #[test]
    fn matrix_to_quaternion() {
        // 90 degrees about z: x -> y.
        let q = quat_from_mat(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let want = quat_from_yaw(std::f64::consts::FRAC_PI_2);
        for i in 0..4 {
            assert!((q[i] - want[i]).abs() < 1e-12, "{q:?}");
        }
        // 180 degrees about x (trace < 0 branch).
        let q = quat_from_mat(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]);
        assert!((q[1].abs() - 1.0).abs() < 1e-12, "{q:?}");
    }
}
