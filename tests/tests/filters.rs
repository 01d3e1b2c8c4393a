//! The controller's filters against scipy (`scipy.signal.bessel`, `freqs_zpk`) and their
//! continuous designs.

use std::process::Command;

use controller::filter::{Cascade, bessel_lowpass};
use hil_tests::reference_python;

#[test]
fn bessel_q_matches_scipy_and_tustin_matches_it_at_low_frequency() {
    let Some(py) = reference_python() else { return };
    let freqs = [1.0, 5.0, 10.8, 30.0, 69.0, 150.0];
    for order in [2usize, 3, 4] {
        let fc = 69.0;
        let script = format!(
            "import numpy as np\nfrom scipy import signal\nz,p,k=signal.bessel({order},2*np.pi*{fc},'low',analog=True,norm='phase',output='zpk')\n\
             w,h=signal.freqs_zpk(z,p,k,worN=2*np.pi*np.array({freqs:?}))\nprint(' '.join('%.17g %.17g'%(x.real,x.imag) for x in h))\n"
        );
        let out = Command::new(&py)
            .args(["-c", &script])
            .output()
            .expect("python");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let vals: Vec<f64> = String::from_utf8(out.stdout)
            .unwrap()
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        let q = bessel_lowpass(order, fc);
        let d = Cascade::tustin(&q, 1e-3, 10.8).unwrap();
        assert!(
            (d.freq(1e-9, 1e-3).norm() - 1.0).abs() < 1e-12,
            "unit DC gain"
        );
        for (i, f) in freqs.iter().enumerate() {
            let scipy = plant::nalgebra::Complex::new(vals[2 * i], vals[2 * i + 1]);
            let ours = q.freq(*f);
            assert!(
                (ours - scipy).norm() < 1e-9,
                "order {order} at {f} Hz: {ours} vs scipy {scipy}"
            );
            if *f <= 30.0 {
                // Tustin with prewarp at 10.8 Hz: the discrete filter matches the continuous
                // design closely at low frequency (exactly at the prewarp frequency).
                let e = (d.freq(*f, 1e-3) - ours).norm();
                let tol = if *f == 10.8 { 1e-9 } else { 0.01 };
                assert!(e < tol, "order {order} at {f} Hz: discrete off by {e}");
            }
        }
        // Bessel phase: the 2nd-order phase-normalised filter s^2 + sqrt(3) s + 1 is at exactly
        // -90 deg at the cutoff, and its group delay is flat: at 10 Hz the phase is linear in f
        // within 0.5 % (the Bessel property the shaping relies on).
        if order == 2 {
            assert!((q.freq(fc).arg().to_degrees() + 90.0).abs() < 1e-9);
            let lin = q.freq(1.0).arg() * 10.0;
            assert!((q.freq(10.0).arg() - lin).abs() < 0.005 * lin.abs());
        }
    }
}
