use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::resection::*;
use acv_core::rotation::from_euler_xyz;

#[test]
fn smoke() {
    let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
    cam.k1 = -0.08;
    let pose = Pose {
        r: from_euler_xyz(
            3.0f64.to_radians() / 60.0,
            -2.0f64.to_radians() / 60.0,
            2.0f64.to_radians(),
        ),
        t_mm: Vec3::new(0.0, 0.0, 5000.0),
    };
    let mut pts = vec![];
    let mut pxs = vec![];
    for j in 0..7 {
        for i in 0..9 {
            let x = [(i as f64 - 4.0) * 30.0, (j as f64 - 3.0) * 30.0, 0.0];
            let uv = cam.project(&pose.transform(&Vec3::new(x[0], x[1], x[2]))).unwrap();
            pts.push(x);
            pxs.push([uv.x, uv.y]);
        }
    }
    let c = Correspondences::new(&pts, &pxs);
    let o = ResectOptions::with_sigma(0.05);
    let r6 = resect_6dof(&cam, &c, &o).unwrap();
    println!(
        "6dof {:?}\n{:?} amb {:?} it {}",
        r6.pose, r6.termination, r6.ambiguity_ratio, r6.iterations
    );
    println!(
        "std a {:?}",
        acv_core::uncertainty::standard_uncertainties(&r6.covariance.frame_a)
    );
    println!(
        "std b {:?}",
        acv_core::uncertainty::standard_uncertainties(&r6.covariance.frame_b)
    );
    let n_c = pose.r * Vec3::new(0.0, 0.0, -1.0);
    let k = MirrorConstraint {
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
        normal_camera: n_c,
        sigma_tilt_rad: 7.5 / 206264.8,
    };
    let r4 = resect_4dof(&cam, &c, &k, &o).unwrap();
    println!("4dof {:?} {:?} it {}", r4.pose, r4.termination, r4.iterations);
    println!(
        "std a {:?}",
        acv_core::uncertainty::standard_uncertainties(&r4.covariance.frame_a)
    );
    println!(
        "std b {:?}",
        acv_core::uncertainty::standard_uncertainties(&r4.covariance.frame_b)
    );
    let rs = resect_soft(&cam, &c, &k, &o).unwrap();
    println!("soft {:?} {:?} it {}", rs.pose, rs.termination, rs.iterations);
    println!(
        "std a {:?}",
        acv_core::uncertainty::standard_uncertainties(&rs.covariance.frame_a)
    );
    println!(
        "std b {:?}",
        acv_core::uncertainty::standard_uncertainties(&rs.covariance.frame_b)
    );
    println!(
        "corr b 6dof {}",
        acv_core::uncertainty::correlation(&r6.covariance.frame_b)
    );
    for r in [&r6, &r4, &rs] {
        assert!((r.pose.t_mm - pose.t_mm).norm() < 1e-6, "{:?}", r.pose.t_mm - pose.t_mm);
        assert!(acv_core::rotation::angle_between(&r.pose.r, &pose.r) < 1e-10);
    }
}
