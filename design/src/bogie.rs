//! The whole bogie as a linear model at any gap and lateral offset
//! (`maglev_controllers::linear`: Eq. 2.12-2.14 generalized as in Eq. 3.2
//! and 4.16, from the simulator's laws), with its actuators as the
//! dissertation compares them: coil voltages (no amplifier, Eq. 2.32),
//! current commands through the amplifiers (Eq. 2.33-2.35), or flux
//! commands through the flux inner loop (`actuator.rs`); rigid only or
//! with the four flexible modes; continuous, or sampled at the loop rate by
//! [`StateSpace::discretized`].

use maglev_calibration::BogieParams;
use maglev_controllers::gains::FluxLoopFile;
use maglev_controllers::linear::{NonlinearBogie, COORDS, OUTPUTS, PSI_INDEX, STATES, Y_INDEX};
use maglev_controllers::{Geometry, LATERALS, MAGNETS};
use nalgebra::DMatrix;

use crate::lti::StateSpace;

/// What drives the coils.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Actuation {
    /// Coil voltages: `L dI/dt = V - R I + L I z'/z` (Eq. 2.32 with ERRATA's sign).
    Voltage,
    /// Current commands through the amplifiers, `V = K_A (Ic - I)` (Eq. 2.33).
    Amplifier,
    /// Flux commands through the flux loop's PI around the amplifiers, the
    /// feed-forward current `Phi_c / k_phi_I` times the amplifier's static
    /// inverse (`actuator.rs`).
    FluxLoop(FluxLoopFile),
}

/// Where and how the bogie is linearized.
#[derive(Debug, Clone, PartialEq)]
pub struct BogieConfig {
    /// 1-based ids of the magnets carrying the bogie.
    pub magnets: Vec<usize>,
    pub staggered: bool,
    pub gap_m: f64,
    /// A lateral offset of the whole bogie at the operating point (m): the
    /// magnets' offsets are their stagger plus it.
    pub lateral_m: f64,
    /// With the four flexible modes (otherwise the rigid coordinates only).
    pub flexible: bool,
    pub actuation: Actuation,
}

/// The linear bogie of `c`: states positions, rates and currents (and the
/// flux loop's integrators), outputs the six gaps, the two lasers and the
/// six Hall flux densities.
pub fn bogie_model(params: &BogieParams, c: &BogieConfig) -> Result<StateSpace, String> {
    if !(c.gap_m > 0.0 && c.gap_m < 0.03) {
        return Err(format!("gap {} m: a gap in metres, 0 to 0.03", c.gap_m));
    }
    let mut geometry = Geometry::new(params, &c.magnets, c.staggered)?;
    for s in geometry.stagger_m.iter_mut() {
        *s += c.lateral_m;
    }
    let bogie = NonlinearBogie::new(params, geometry.clone(), c.gap_m)?;
    let op = bogie.operating_point();
    let (mut a, mut b, cm) = bogie.linearize(&op);
    let ka = params.amplifier.gain_v_per_a;
    let mut names: Vec<String> = maglev_controllers::gate::coordinate_names(params);
    names.extend(names.clone().iter().map(|n| format!("{n}'")));
    names.extend((1..=MAGNETS).map(|i| format!("I{i}")));
    let mut inputs: Vec<String> = (1..=MAGNETS).map(|i| format!("Ic{i}")).collect();
    let outputs: Vec<String> = (1..=MAGNETS)
        .map(|i| format!("gap{i}"))
        .chain((1..=LATERALS).map(|l| format!("laser{l}")))
        .chain((1..=MAGNETS).map(|i| format!("B{i}")))
        .collect();
    let mut ss = match c.actuation {
        Actuation::Amplifier => StateSpace::continuous(a, b, cm, [names, inputs, outputs]),
        Actuation::Voltage => {
            // K_A (Ic - I) = V: the amplifier's feedback leaves the coil.
            for i in 0..MAGNETS {
                let ci = 2 * COORDS + i;
                a[(ci, ci)] += b[(ci, i)];
            }
            b /= ka;
            inputs = (1..=MAGNETS).map(|i| format!("V{i}")).collect();
            StateSpace::continuous(a, b, cm, [names, inputs, outputs])
        }
        Actuation::FluxLoop(f) => {
            // Ic = ff Phi_c + kp (Phi_c - Phi) + ki xi,  xi' = Phi_c - Phi,
            // Phi = A_pole B (the Hall rows of C).
            let magnet = maglev_calibration::MagnetModel::new(&params.magnet);
            let area = magnet.pole_area_m2;
            let n = STATES + MAGNETS;
            let hall = cm.view((MAGNETS + LATERALS, 0), (MAGNETS, STATES)) * area;
            let amp = (ka + params.magnet.coil_resistance_ohm) / ka;
            let mut af = DMatrix::zeros(n, n);
            af.view_mut((0, 0), (STATES, STATES))
                .copy_from(&(&a - &b * &hall * f.kp_a_per_wb));
            af.view_mut((0, STATES), (STATES, MAGNETS))
                .copy_from(&(&b * f.ki_a_per_wb_s));
            af.view_mut((STATES, 0), (MAGNETS, STATES))
                .copy_from(&(-&hall));
            let mut bf = DMatrix::zeros(n, MAGNETS);
            for i in geometry.active_indices() {
                let wb_per_a =
                    magnet.flux_wb(magnet.flux_density_t(1.0, c.gap_m, geometry.stagger_m[i]));
                let per_flux = amp / wb_per_a + f.kp_a_per_wb;
                for r in 0..STATES {
                    bf[(r, i)] = b[(r, i)] * per_flux;
                }
                bf[(STATES + i, i)] = 1.0;
            }
            let mut cf = DMatrix::zeros(OUTPUTS, n);
            cf.view_mut((0, 0), (OUTPUTS, STATES)).copy_from(&cm);
            names.extend((1..=MAGNETS).map(|i| format!("xi{i}")));
            inputs = (1..=MAGNETS).map(|i| format!("Phi_c{i}")).collect();
            StateSpace::continuous(af, bf, cf, [names, inputs, outputs])
        }
    };
    if !c.flexible {
        let rigid = [0, 1, 2, Y_INDEX, PSI_INDEX];
        let keep: Vec<usize> = rigid
            .iter()
            .copied()
            .chain(rigid.iter().map(|k| COORDS + k))
            .chain(2 * COORDS..ss.a.nrows())
            .collect();
        ss = ss.keep_states(&keep);
    }
    Ok(ss)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unstable(ss: &StateSpace) -> Vec<f64> {
        let mut v: Vec<f64> = ss
            .poles_s()
            .iter()
            .filter(|s| s.re > 1e-6)
            .map(|s| s.re)
            .collect();
        v.sort_by(f64::total_cmp);
        v
    }

    #[test]
    fn the_flux_loop_takes_most_of_the_negative_spring_and_rigid_drops_the_modes() {
        let p = BogieParams::odu_bogie().unwrap();
        let gains = maglev_controllers::GainFile::shipped("six-decentralized-flux", &p).unwrap();
        let config = |actuation, flexible| BogieConfig {
            magnets: vec![1, 2, 3, 4, 5, 6],
            staggered: false,
            gap_m: p.gap.nominal_m,
            lateral_m: 0.0,
            flexible,
            actuation,
        };
        let amp = bogie_model(&p, &config(Actuation::Amplifier, true)).unwrap();
        let volt = bogie_model(&p, &config(Actuation::Voltage, true)).unwrap();
        let flux = bogie_model(
            &p,
            &config(Actuation::FluxLoop(gains.flux_loop.unwrap()), true),
        )
        .unwrap();
        let rigid = bogie_model(&p, &config(Actuation::Amplifier, false)).unwrap();
        let (ua, uv, uf) = (unstable(&amp), unstable(&volt), unstable(&flux));
        println!("unstable poles: amplifier {ua:.1?}, voltage {uv:.1?}, flux loop {uf:.1?}");
        // Heave, roll and pitch diverge with the currents held, and with
        // the coils on voltages (their back-EMF slows the divergence).
        assert_eq!(ua.len(), 3);
        assert_eq!(uv.len(), 3);
        // Holding the flux leaves -41 kN/m of the -700 kN/m per magnet:
        // heave, roll and pitch diverge about four times slower.
        assert_eq!(uf.len(), 3);
        assert!(
            (0..3).all(|k| uf[k] < 0.35 * ua[k]),
            "{uf:?} against {ua:?}"
        );
        assert_eq!(rigid.a.nrows(), 16);
        assert_eq!(amp.a.nrows(), STATES);
        let sampled = amp.discretized(1.0 / p.sensors.sample_rate_hz);
        assert_eq!(unstable(&sampled).len(), 3);
    }
}
