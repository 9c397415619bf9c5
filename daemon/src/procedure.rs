//! Levitation procedures as files (`calibration/procedures/*.toml`): the
//! stages preflight, arm, lift, hold (with an optional test input), land and
//! disarm, each with its exit conditions and its timeout. Validated before
//! a run against the parameter and gain files; every error names the file,
//! the field and the value.

use std::path::{Path, PathBuf};

use maglev_calibration::{read_toml, BogieParams, Checker, FileError, Loaded};
use maglev_controllers::GainFile;
use maglev_sim::track::TrackConfig;
use serde::{Deserialize, Serialize};

use crate::profile::Ramp;

/// A stage of a procedure, in the order they run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[repr(u8)]
pub enum StageKind {
    #[default]
    Preflight = 0,
    Arm = 1,
    Lift = 2,
    Hold = 3,
    Land = 4,
    Disarm = 5,
    /// Not a stage: the loop has finished.
    Done = 6,
}

impl StageKind {
    pub const STAGES: [StageKind; 6] = [
        StageKind::Preflight,
        StageKind::Arm,
        StageKind::Lift,
        StageKind::Hold,
        StageKind::Land,
        StageKind::Disarm,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Preflight => "preflight",
            Self::Arm => "arm",
            Self::Lift => "lift",
            Self::Hold => "hold",
            Self::Land => "land",
            Self::Disarm => "disarm",
            Self::Done => "done",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// A procedure file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcedureFile {
    /// One line for `maglevd procedures`.
    pub description: String,
    /// The gain file, relative to this file's folder.
    pub gains: PathBuf,
    pub preflight: Preflight,
    pub arm: Arm,
    pub lift: Lift,
    pub hold: Hold,
    pub land: Land,
    pub disarm: Disarm,
    /// Simulated: the bogie runs along the girder during the hold (chapter
    /// 5; sim backend only). Its `start_s` counts from the hold's start.
    #[serde(default)]
    pub track: Option<TrackConfig>,
    /// Where the ride quality is measured on a track run.
    #[serde(default)]
    pub ride_quality: Option<RideQualityWindow>,
}

/// The ride quality's window: from when the bogie has passed `settle_spans`
/// spans (the start's transient gone; Sec. 5.8 shows the runs "after the
/// vehicle has passed ten girders") to the end of its run along the track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RideQualityWindow {
    pub settle_spans: u32,
}

impl ProcedureFile {
    /// The ride quality's window on the track run, in plant time from the
    /// loop's start (s), when the procedure has a track.
    pub fn ride_window_s(&self, params: &BogieParams, hold_start_s: f64) -> Option<(f64, f64)> {
        let t = self.track?;
        let per_span_s = TrackConfig::period_m(&params.girder) / t.speed_m_s;
        let settle = self
            .ride_quality
            .map_or(DEFAULT_SETTLE_SPANS, |r| r.settle_spans);
        let start = hold_start_s + t.start_s;
        Some((
            start + f64::from(settle) * per_span_s,
            start + f64::from(t.spans) * per_span_s,
        ))
    }

    /// The plant's track: the procedure's, its start in plant time.
    pub fn plant_track(&self, hold_start_s: f64) -> Option<TrackConfig> {
        self.track.map(|t| TrackConfig {
            start_s: hold_start_s + t.start_s,
            ..t
        })
    }
}

/// Spans passed before the ride quality is measured, unless the procedure says.
pub const DEFAULT_SETTLE_SPANS: u32 = 2;

/// Sensors plausible at rest, interlock inputs clear, files valid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preflight {
    /// Every active magnet's gap within this of `gap.resting_m` (m).
    pub gap_tolerance_m: f64,
    /// Every active magnet's Hall reading below this (T).
    pub hall_max_t: f64,
    /// Both lasers below this (m).
    pub lateral_max_m: f64,
    /// The conditions must hold this long without a break (s).
    pub settle_s: f64,
    pub timeout_s: f64,
}

/// Amplifiers enabled at zero current.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// How long the amplifiers are held enabled at zero current before the lift (s).
    pub duration_s: f64,
    /// Monitored currents must stay below this meanwhile (A).
    pub current_max_a: f64,
    pub timeout_s: f64,
}

/// From resting to nominal along a smooth, jerk-limited profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lift {
    /// Length of the profile (s).
    pub duration_s: f64,
    /// The profile's peak jerk must not exceed this (m/s^3).
    pub max_jerk_m_s3: f64,
    /// Exit: every active gap within this of nominal (m) ...
    pub settle_tolerance_m: f64,
    /// ... for this long without a break (s).
    pub settle_s: f64,
    pub timeout_s: f64,
}

/// Levitated at nominal for a while, optionally with a test input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hold {
    pub duration_s: f64,
    /// Throughout: every active gap within this of its setpoint (m), or land.
    pub max_gap_error_m: f64,
    #[serde(default)]
    pub test_input: Option<TestInput>,
}

/// A test input during the hold; times are from the hold's start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TestInput {
    /// The gap setpoint of every active magnet steps by `amplitude_m` (down
    /// positive); the controller's rate limiter makes it a steep ramp.
    GapStep { amplitude_m: f64, start_s: f64 },
    /// `amplitude_m sin(2 pi f (t - start))` on the gap setpoints.
    Sinusoid {
        amplitude_m: f64,
        freq_hz: f64,
        start_s: f64,
        duration_s: f64,
    },
    /// A linear chirp from `start_hz` to `end_hz` on the gap setpoints.
    Chirp {
        amplitude_m: f64,
        start_hz: f64,
        end_hz: f64,
        start_s: f64,
        duration_s: f64,
    },
    /// Simulated: the 1-cosine lateral wind gust of Sec. 3.5.3.
    WindGust {
        amplitude_n: f64,
        start_s: f64,
        duration_s: f64,
        rise_s: f64,
    },
    /// Simulated: the rail moves sinusoidally (cases 4-a / 4-b).
    GapVariation {
        amplitude_m: f64,
        freq_hz: f64,
        start_s: f64,
        duration_s: f64,
    },
    /// Simulated: extra mass set on the bogie.
    PayloadStep { mass_kg: f64, start_s: f64 },
    /// Simulated: the bogie is held at a lateral offset from the run's start
    /// and released `release_s` into the hold (cases 2-a / 2-b).
    LateralRelease { offset_m: f64, release_s: f64 },
}

/// The time into a window that starts at `start_s` and lasts `duration_s`,
/// open at both ends; None outside it (the test input is then zero).
fn within(t_s: f64, start_s: f64, duration_s: f64) -> Option<f64> {
    let tau = t_s - start_s;
    (tau > 0.0 && tau < duration_s).then_some(tau)
}

impl TestInput {
    pub fn name(&self) -> &'static str {
        match self {
            Self::GapStep { .. } => "gap_step",
            Self::Sinusoid { .. } => "sinusoid",
            Self::Chirp { .. } => "chirp",
            Self::WindGust { .. } => "wind_gust",
            Self::GapVariation { .. } => "gap_variation",
            Self::PayloadStep { .. } => "payload_step",
            Self::LateralRelease { .. } => "lateral_release",
        }
    }

    /// Whether the input acts on the simulated plant (needs the sim backend).
    pub fn is_simulated_disturbance(&self) -> bool {
        !matches!(
            self,
            Self::GapStep { .. } | Self::Sinusoid { .. } | Self::Chirp { .. }
        )
    }

    /// When the input starts, from the hold's start (s).
    pub fn start_s(&self) -> f64 {
        match *self {
            Self::GapStep { start_s, .. }
            | Self::Sinusoid { start_s, .. }
            | Self::Chirp { start_s, .. }
            | Self::WindGust { start_s, .. }
            | Self::GapVariation { start_s, .. }
            | Self::PayloadStep { start_s, .. } => start_s,
            Self::LateralRelease { release_s, .. } => release_s,
        }
    }

    /// Whether the bogie is held laterally `t_s` into the hold (negative
    /// before it): the lateral release holds it from the run's start until
    /// `release_s` into the hold. The sequencer passes it to the controller
    /// as `Setpoints::lateral_held`, so the centralized lateral and yaw loops
    /// do not act against the restraint and the release is bumpless.
    pub fn holds_lateral(&self, t_s: f64) -> bool {
        matches!(*self, Self::LateralRelease { release_s, .. } if t_s < release_s)
    }

    /// The offset it adds to every active gap setpoint `t_s` into the hold (m).
    pub fn gap_offset_m(&self, t_s: f64) -> f64 {
        use std::f64::consts::PI;
        match *self {
            Self::GapStep {
                amplitude_m,
                start_s,
            } => {
                if t_s >= start_s {
                    amplitude_m
                } else {
                    0.0
                }
            }
            Self::Sinusoid {
                amplitude_m,
                freq_hz,
                start_s,
                duration_s,
            } => within(t_s, start_s, duration_s)
                .map_or(0.0, |tau| amplitude_m * (2.0 * PI * freq_hz * tau).sin()),
            Self::Chirp {
                amplitude_m,
                start_hz,
                end_hz,
                start_s,
                duration_s,
            } => within(t_s, start_s, duration_s).map_or(0.0, |tau| {
                let k = (end_hz - start_hz) / duration_s;
                amplitude_m * (2.0 * PI * (start_hz * tau + 0.5 * k * tau * tau)).sin()
            }),
            _ => 0.0,
        }
    }
}

/// Back to resting, currents to zero.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Land {
    /// Length of the profile from the present setpoint to the landing target (s).
    pub duration_s: f64,
    /// The landing target lies this far beyond `gap.resting_m` (m), so the
    /// skids, not the magnets, end up carrying the bogie.
    pub beyond_resting_m: f64,
    /// Exit: every active gap at least `resting_m - landed_tolerance_m` ...
    pub landed_tolerance_m: f64,
    /// ... for this long (s).
    pub settle_s: f64,
    pub timeout_s: f64,
}

/// Currents ramped to zero, amplifiers disabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disarm {
    /// The current commands fall linearly to zero over this time (s), then
    /// the amplifiers are disabled.
    pub current_ramp_s: f64,
    /// Exit: every monitored current below this (A).
    pub current_below_a: f64,
    pub timeout_s: f64,
}

/// A validated procedure with its files.
#[derive(Debug, Clone)]
pub struct Procedure {
    /// The file's stem (`six-decentralized`).
    pub name: String,
    pub file: Loaded<ProcedureFile>,
    pub gains: Loaded<GainFile>,
}

impl Procedure {
    /// The gain file's path as the procedure names it.
    pub fn gains_path(file: &Path, p: &ProcedureFile) -> PathBuf {
        crate::config::tidy(&file.parent().unwrap_or(Path::new(".")).join(&p.gains))
    }

    /// Reads and validates a procedure file, its gain file, and their fit
    /// to the parameter file. `simulated` says whether the backend can
    /// apply simulated disturbances.
    pub fn load(path: &Path, params: &BogieParams, simulated: bool) -> Result<Self, FileError> {
        let file: Loaded<ProcedureFile> = read_toml(path)?;
        let gains_path = Self::gains_path(path, &file.value);
        if !gains_path.is_file() {
            return Err(FileError::new(
                path,
                "gains",
                file.value.gains.display(),
                &format!("names no file (looked for {})", gains_path.display()),
            ));
        }
        let gains = GainFile::load(&gains_path, params)?;
        file.value.validate(path, params, &gains.value, simulated)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Ok(Self { name, file, gains })
    }

    /// The lift's ramp.
    pub fn lift_ramp(&self, params: &BogieParams) -> Ramp {
        lift_ramp(&self.file.value, params)
    }
}

fn lift_ramp(p: &ProcedureFile, params: &BogieParams) -> Ramp {
    Ramp {
        from: params.gap.resting_m,
        to: params.gap.nominal_m,
        duration_s: p.lift.duration_s,
    }
}

impl ProcedureFile {
    /// Every rule; the first violation names its field.
    pub fn validate(
        &self,
        file: &Path,
        params: &BogieParams,
        gains: &GainFile,
        simulated: bool,
    ) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let g = &params.gap;
        c.require(
            !self.description.trim().is_empty() && !self.description.contains('\n'),
            "description",
            format!("{:?}", self.description),
            "must be one non-empty line",
        );

        let pf = &self.preflight;
        c.positive("preflight.gap_tolerance_m", pf.gap_tolerance_m);
        c.positive("preflight.hall_max_t", pf.hall_max_t);
        c.positive("preflight.lateral_max_m", pf.lateral_max_m);
        c.non_negative("preflight.settle_s", pf.settle_s);
        timeout(&mut c, "preflight", pf.timeout_s, pf.settle_s);

        let a = &self.arm;
        c.non_negative("arm.duration_s", a.duration_s);
        c.positive("arm.current_max_a", a.current_max_a);
        timeout(&mut c, "arm", a.timeout_s, a.duration_s);

        let l = &self.lift;
        c.positive("lift.duration_s", l.duration_s);
        c.positive("lift.max_jerk_m_s3", l.max_jerk_m_s3);
        c.positive("lift.settle_tolerance_m", l.settle_tolerance_m);
        c.non_negative("lift.settle_s", l.settle_s);
        timeout(&mut c, "lift", l.timeout_s, l.duration_s + l.settle_s);
        if l.duration_s.is_finite() && l.duration_s > 0.0 {
            let ramp = lift_ramp(self, params);
            c.require(
                ramp.peak_jerk() <= l.max_jerk_m_s3,
                "lift.duration_s",
                l.duration_s,
                &format!(
                    "is too short: the profile's peak jerk {:.4} m/s^3 exceeds lift.max_jerk_m_s3 = {}",
                    ramp.peak_jerk(),
                    l.max_jerk_m_s3
                ),
            );
            c.require(
                ramp.peak_rate() <= gains.setpoint_rate_m_s,
                "lift.duration_s",
                l.duration_s,
                &format!(
                    "is too short: the profile's peak rate {:.4} m/s exceeds the gain file's setpoint_rate_m_s = {}",
                    ramp.peak_rate(),
                    gains.setpoint_rate_m_s
                ),
            );
        }
        c.require(
            l.settle_tolerance_m < g.nominal_m - g.min_safe_m,
            "lift.settle_tolerance_m",
            l.settle_tolerance_m,
            "must be smaller than the margin gap.nominal_m - gap.min_safe_m",
        );

        let h = &self.hold;
        c.positive("hold.duration_s", h.duration_s);
        c.positive("hold.max_gap_error_m", h.max_gap_error_m);
        c.require(
            h.max_gap_error_m < g.nominal_m - g.min_safe_m,
            "hold.max_gap_error_m",
            h.max_gap_error_m,
            "must be smaller than the margin gap.nominal_m - gap.min_safe_m",
        );
        if let Some(t) = &h.test_input {
            check_test_input(&mut c, t, h, params, simulated);
        }

        let d = &self.land;
        c.positive("land.duration_s", d.duration_s);
        c.non_negative("land.beyond_resting_m", d.beyond_resting_m);
        c.require(
            g.resting_m + d.beyond_resting_m < g.max_safe_m,
            "land.beyond_resting_m",
            d.beyond_resting_m,
            "puts the landing target at or past gap.max_safe_m",
        );
        c.positive("land.landed_tolerance_m", d.landed_tolerance_m);
        c.non_negative("land.settle_s", d.settle_s);
        timeout(&mut c, "land", d.timeout_s, d.duration_s + d.settle_s);
        if d.duration_s.is_finite() && d.duration_s > 0.0 {
            let ramp = Ramp {
                from: g.nominal_m,
                to: g.resting_m + d.beyond_resting_m,
                duration_s: d.duration_s,
            };
            c.require(
                ramp.peak_jerk() <= l.max_jerk_m_s3,
                "land.duration_s",
                d.duration_s,
                &format!(
                    "is too short: the profile's peak jerk {:.4} m/s^3 exceeds lift.max_jerk_m_s3 = {}",
                    ramp.peak_jerk(),
                    l.max_jerk_m_s3
                ),
            );
            c.require(
                ramp.peak_rate() <= gains.setpoint_rate_m_s,
                "land.duration_s",
                d.duration_s,
                &format!(
                    "is too short: the profile's peak rate {:.4} m/s exceeds the gain file's setpoint_rate_m_s = {}",
                    ramp.peak_rate(),
                    gains.setpoint_rate_m_s
                ),
            );
        }

        let x = &self.disarm;
        c.non_negative("disarm.current_ramp_s", x.current_ramp_s);
        c.positive("disarm.current_below_a", x.current_below_a);
        timeout(&mut c, "disarm", x.timeout_s, x.current_ramp_s);
        self.check_track(&mut c, params, simulated);
        c.finish()
    }

    /// The track run: valid, simulated, inside the hold, and longer than its
    /// ride quality's settling.
    fn check_track(&self, c: &mut Checker, params: &BogieParams, simulated: bool) {
        if let Some(w) = &self.ride_quality {
            c.require(
                self.track.is_some(),
                "ride_quality",
                w.settle_spans,
                "is measured on a track run: the procedure needs a [track] section",
            );
        }
        let Some(t) = &self.track else { return };
        c.require(
            simulated,
            "track",
            "[track]",
            "the girder is simulated: it needs --backend sim",
        );
        t.check(c, "track");
        if t.speed_m_s > 0.0 && t.spans > 0 {
            let end_s = t.start_s + t.run_s(&params.girder);
            c.require(
                end_s <= self.hold.duration_s,
                "hold.duration_s",
                self.hold.duration_s,
                &format!(
                    "is too short for the track run: it ends {end_s:.3} s into the hold \
                     (track.start_s + track.spans spans at track.speed_m_s)"
                ),
            );
        }
        let settle = self
            .ride_quality
            .map_or(DEFAULT_SETTLE_SPANS, |r| r.settle_spans);
        c.require(
            settle < t.spans,
            "ride_quality.settle_spans",
            settle,
            &format!(
                "must be fewer than track.spans = {}, or nothing is measured",
                t.spans
            ),
        );
    }
}

/// A stage's timeout: finite, positive, and longer than what the stage needs.
fn timeout(c: &mut Checker, stage: &str, timeout_s: f64, needs_s: f64) {
    let field = format!("{stage}.timeout_s");
    c.positive(&field, timeout_s);
    c.require(
        timeout_s > needs_s,
        &field,
        timeout_s,
        &format!("must be longer than the stage's own duration and settle time ({needs_s} s)"),
    );
}

fn check_test_input(
    c: &mut Checker,
    t: &TestInput,
    h: &Hold,
    params: &BogieParams,
    simulated: bool,
) {
    let f = "hold.test_input";
    c.require(
        simulated || !t.is_simulated_disturbance(),
        &format!("{f}.kind"),
        t.name(),
        "is a simulated disturbance: it needs --backend sim",
    );
    let g = &params.gap;
    let within = |c: &mut Checker, field: &str, start_s: f64, duration_s: f64| {
        c.non_negative(&format!("{f}.start_s"), start_s);
        c.positive(&format!("{f}.{field}"), duration_s);
        c.require(
            start_s + duration_s <= h.duration_s,
            &format!("{f}.{field}"),
            duration_s,
            &format!(
                "the input must end within the hold (hold.duration_s = {})",
                h.duration_s
            ),
        );
    };
    let gap_amplitude = |c: &mut Checker, a: f64| {
        c.require(
            a.is_finite()
                && a.abs() > 0.0
                && a.abs() + h.max_gap_error_m < g.nominal_m - g.min_safe_m,
            &format!("{f}.amplitude_m"),
            a,
            "must be non-zero, and with hold.max_gap_error_m keep the gap above gap.min_safe_m",
        );
    };
    let nyquist = params.sensors.sample_rate_hz / 2.0;
    let frequency = |c: &mut Checker, field: &str, v: f64| {
        c.require(
            v.is_finite() && v > 0.0 && v < nyquist,
            &format!("{f}.{field}"),
            v,
            "must be above zero and below half the loop rate",
        );
    };
    match *t {
        TestInput::GapStep {
            amplitude_m,
            start_s,
        } => {
            gap_amplitude(c, amplitude_m);
            c.non_negative(&format!("{f}.start_s"), start_s);
            c.require(
                start_s < h.duration_s,
                &format!("{f}.start_s"),
                start_s,
                "must be within the hold",
            );
        }
        TestInput::Sinusoid {
            amplitude_m,
            freq_hz,
            start_s,
            duration_s,
        } => {
            gap_amplitude(c, amplitude_m);
            frequency(c, "freq_hz", freq_hz);
            within(c, "duration_s", start_s, duration_s);
        }
        TestInput::Chirp {
            amplitude_m,
            start_hz,
            end_hz,
            start_s,
            duration_s,
        } => {
            gap_amplitude(c, amplitude_m);
            frequency(c, "start_hz", start_hz);
            frequency(c, "end_hz", end_hz);
            within(c, "duration_s", start_s, duration_s);
        }
        TestInput::WindGust {
            amplitude_n,
            start_s,
            duration_s,
            rise_s,
        } => {
            c.require(
                amplitude_n.is_finite() && amplitude_n != 0.0,
                &format!("{f}.amplitude_n"),
                amplitude_n,
                "must be a finite, non-zero force",
            );
            within(c, "duration_s", start_s, duration_s);
            c.positive(&format!("{f}.rise_s"), rise_s);
            c.require(
                2.0 * rise_s <= duration_s,
                &format!("{f}.rise_s"),
                rise_s,
                "the gust's two edges must fit inside its duration",
            );
        }
        TestInput::GapVariation {
            amplitude_m,
            freq_hz,
            start_s,
            duration_s,
        } => {
            gap_amplitude(c, amplitude_m);
            frequency(c, "freq_hz", freq_hz);
            within(c, "duration_s", start_s, duration_s);
        }
        TestInput::PayloadStep { mass_kg, start_s } => {
            c.require(
                mass_kg.is_finite() && mass_kg > 0.0 && mass_kg <= 0.5 * params.vehicle.mass_kg,
                &format!("{f}.mass_kg"),
                mass_kg,
                "must be above zero and at most half the bogie's mass",
            );
            c.non_negative(&format!("{f}.start_s"), start_s);
            c.require(
                start_s < h.duration_s,
                &format!("{f}.start_s"),
                start_s,
                "must be within the hold",
            );
        }
        TestInput::LateralRelease {
            offset_m,
            release_s,
        } => {
            let range = params.sensors.lateral_sensor.range_m;
            c.require(
                offset_m.is_finite()
                    && offset_m != 0.0
                    && offset_m > range[0]
                    && offset_m < range[1],
                &format!("{f}.offset_m"),
                offset_m,
                "must be non-zero and inside the lateral sensors' range",
            );
            c.non_negative(&format!("{f}.release_s"), release_s);
            c.require(
                release_s < h.duration_s,
                &format!("{f}.release_s"),
                release_s,
                "must be within the hold",
            );
        }
    }
}

/// The folder of the shipped procedures.
pub fn procedures_dir() -> PathBuf {
    crate::config::tidy(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/procedures"))
}

/// Resolves `PROCEDURE` on the command line: a path to a file (or to a
/// directory, which the caller refuses as such), or the name of a file in
/// `dir` (with or without `.toml`).
pub fn resolve(name_or_path: &str, dir: &Path) -> PathBuf {
    let as_path = Path::new(name_or_path);
    if as_path.is_file() || as_path.is_dir() {
        return as_path.to_path_buf();
    }
    let file = if name_or_path.ends_with(".toml") {
        name_or_path.to_string()
    } else {
        format!("{name_or_path}.toml")
    };
    dir.join(file)
}

/// The procedure files in `dir`, sorted by name.
pub fn list(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinusoid_and_chirp_run_only_inside_their_window() {
        let sine = TestInput::Sinusoid {
            amplitude_m: 0.0005,
            freq_hz: 2.0,
            start_s: 1.0,
            duration_s: 2.0,
        };
        assert_eq!(sine.gap_offset_m(0.9), 0.0);
        assert!(
            (sine.gap_offset_m(1.125) - 0.0005).abs() < 1e-12,
            "a quarter period in"
        );
        assert_eq!(sine.gap_offset_m(3.0), 0.0);
        let chirp = TestInput::Chirp {
            amplitude_m: 0.0002,
            start_hz: 0.5,
            end_hz: 20.0,
            start_s: 0.5,
            duration_s: 3.0,
        };
        assert_eq!(chirp.gap_offset_m(0.5), 0.0);
        assert_eq!(chirp.gap_offset_m(3.6), 0.0);
        // Phase 2 pi (f0 tau + k tau^2 / 2): at tau = 0.5 s, 2 pi (0.25 + 0.8125).
        let want = 0.0002 * (2.0 * std::f64::consts::PI * (0.25 + 0.5 * 6.5 * 0.25_f64)).sin();
        assert!((chirp.gap_offset_m(1.0) - want).abs() < 1e-15);
    }

    #[test]
    fn a_lateral_release_holds_the_bogie_from_the_run_start_until_its_release() {
        let release = TestInput::LateralRelease {
            offset_m: 0.002,
            release_s: 1.0,
        };
        assert!(release.holds_lateral(-2.5), "in the lift, before the hold");
        assert!(release.holds_lateral(0.999));
        assert!(!release.holds_lateral(1.0));
        let gust = TestInput::PayloadStep {
            mass_kg: 100.0,
            start_s: 1.0,
        };
        assert!(!gust.holds_lateral(0.0));
    }
}
