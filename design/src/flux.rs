//! Case 4 (Sec. 4.6.4 case 4-a, Sec. 4.7.1 case 4-b) by the linear loop:
//! the gap-error RMS under the track gap variation (the rails moving 1 mm
//! at 2 Hz) without the flux loop, with it and the outer loops the flux
//! file has (retuned, as the dissertation's "totally different" gains),
//! and with it and the outer loops placed on the targets of the file
//! without flux. The second minus the third is what the retuning gives,
//! the third minus the first what the inner loop alone gives.

use maglev_calibration::BogieParams;
use maglev_controllers::gains::GainFile;

use crate::place::{nominal_model, place, unknowns_of};
use crate::targets::{targets_path, Targets};

/// The three gap-error RMS values (m) of one scheme.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FluxComparison {
    pub scheme: String,
    pub without_flux_rms_m: f64,
    pub flux_retuned_rms_m: f64,
    pub flux_same_targets_rms_m: f64,
}

impl FluxComparison {
    /// Percent better than without flux, for each flux variant.
    pub fn improvements(&self) -> (f64, f64) {
        let better = |v: f64| 100.0 * (self.without_flux_rms_m - v) / self.without_flux_rms_m;
        (
            better(self.flux_retuned_rms_m),
            better(self.flux_same_targets_rms_m),
        )
    }
}

/// The gap-error RMS over the active magnets of `gains` in steady state
/// under the parameter file's gap variation, by the linear loop.
pub fn gap_variation_rms(params: &BogieParams, gains: &GainFile) -> Result<f64, String> {
    let v = &params.disturbances.gap_variation;
    let model = nominal_model(params, gains)?;
    let h = model.rail_response(2.0 * std::f64::consts::PI * v.freq_hz);
    let active: Vec<usize> = gains
        .magnets
        .iter()
        .filter_map(|id| params.magnet_index(*id))
        .collect();
    let mean_square =
        active.iter().map(|&i| h[i].norm_sqr()).sum::<f64>() / active.len().max(1) as f64;
    Ok(v.amplitude_m * (mean_square / 2.0).sqrt())
}

/// `flux` (`six-decentralized-flux`) with its outer loops placed on the
/// targets of `plain` (`six-decentralized`), its flux loop as it is.
pub fn flux_with_plain_targets(
    params: &BogieParams,
    plain: &str,
    flux: &str,
) -> Result<GainFile, String> {
    let load = |name: &str| {
        Targets::load(&targets_path(name), params)
            .map(|l| l.value)
            .map_err(|e| e.to_string())
    };
    let (plain_t, mut flux_t) = (load(plain)?, load(flux)?);
    flux_t.gap_loop = plain_t.gap_loop.clone();
    flux_t.modes = plain_t.modes.clone();
    let start = GainFile::shipped(flux, params).map_err(|e| e.to_string())?;
    Ok(place(params, &flux_t, &unknowns_of(&start))?.gains)
}

/// Case 4 for the six-magnet decentralized and centralized schemes.
pub fn case4(params: &BogieParams) -> Result<Vec<FluxComparison>, String> {
    ["six-decentralized", "six-centralized"]
        .iter()
        .map(|plain| {
            let flux = format!("{plain}-flux");
            let shipped = |n: &str| GainFile::shipped(n, params).map_err(|e| e.to_string());
            Ok(FluxComparison {
                scheme: plain.to_string(),
                without_flux_rms_m: gap_variation_rms(params, &shipped(plain)?)?,
                flux_retuned_rms_m: gap_variation_rms(params, &shipped(&flux)?)?,
                flux_same_targets_rms_m: gap_variation_rms(
                    params,
                    &flux_with_plain_targets(params, plain, &flux)?,
                )?,
            })
        })
        .collect()
}
