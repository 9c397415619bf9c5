//! Replay of a log the daemon wrote: a lockstep six-decentralized run into
//! a temporary folder, loaded, scrubbed into the hold (levitated near
//! 10 mm, every magnet green) and to the end (landed on the skids, the run
//! succeeded). The stage, interlock and event panels are snapshots at both
//! sizes; the readings (which move with any change to the simulator) are
//! asserted as physical truths, and the whole screen by its content.

mod common;

use common::{check_snapshot, fg_at, render, text};
use maglev_tui::app::{App, LoopHealth, Source, StageState};
use maglev_tui::console::seek_to;
use maglev_tui::keys::Seek;
use maglev_tui::replay::Replay;
use maglev_tui::views::{self, events, interlocks, stages};
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::Frame;

type View = fn(&mut Frame, Rect, &App);

/// The log's name has its UTC start and the tick's timings are wall-clock:
/// both are fixed for the snapshots.
fn for_snapshot(mut app: App) -> App {
    if let Source::Replay { file, .. } = &mut app.source {
        *file = "six-decentralized.mcap".into();
    }
    app.health = LoopHealth {
        compute_ns_max: Some(12_000),
        run_compute_ns_max: 20_000,
        ..app.health
    };
    app
}

#[test]
fn a_daemon_log_replays_into_the_hold_and_to_the_landing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut opts = maglevd::RunOptions::new("six-decentralized");
    opts.log_dir = Some(dir.path().to_path_buf());
    opts.seed = 7;
    let report = maglevd::run(&opts, None).expect("the run starts");
    assert!(report.succeeded, "{}", report.summary_text());

    let r = Replay::open(&report.log_path).expect("the log loads");
    assert_eq!(r.procedure.as_deref(), Some("six-decentralized"));
    let end = r.state_at(r.end_s);
    let hold = end
        .stages
        .iter()
        .find(|s| s.stage == "hold")
        .expect("a hold row");
    let entered = hold.entered_s.expect("the hold was entered");
    assert!(matches!(hold.state, StageState::Completed { took_s } if (took_s - 4.0).abs() < 0.01));

    let app = r.state_at(entered + 2.0);
    assert_eq!(app.stage.as_deref(), Some("hold"));
    let progress = app.stage_time_s.expect("stage time");
    assert!((progress - 2.0).abs() < 0.03, "{progress}");
    for (i, m) in app.magnets.iter().enumerate() {
        let g = m.gap_m.mid().expect("a gap");
        assert!((g - 0.010).abs() < 0.5e-3, "magnet {}: {g} m", i + 1);
        assert!(
            m.current_a.mid().expect("a current") > 5.0,
            "it carries the bogie"
        );
    }
    assert_eq!(app.interlocks.first_fault, "none");
    assert!(app.history.len() > 100, "the charts have the run so far");
    for (w, h) in [(80, 24), (160, 48)] {
        let shown = for_snapshot(app.clone());
        let b = render(w, h, |f| views::draw(f, &shown));
        for k in 1..=6 {
            assert_eq!(fg_at(&b, &format!("M{k} ")), Color::Green, "{}", text(&b));
        }
        assert!(text(&b).contains("NOW  hold"));
        assert!(text(&b).contains("REPLAY six-decentralized.mcap"));
        for (name, view) in [
            ("stages", stages::render as View),
            ("interlocks", interlocks::render),
            ("events", events::render),
        ] {
            let b = render(w, h, |f| {
                let area = f.area();
                view(f, area, &shown)
            });
            check_snapshot(&format!("replay_hold_{name}_{w}x{h}"), &b);
        }
    }

    // Scrubbing keeps the screen's own state and stops at the ends.
    let mut scrubbed = app.clone();
    scrubbed.ui.window = 0;
    let later = seek_to(&r, &scrubbed, Seek::By(1.0));
    assert_eq!(later.ui.window, 0);
    assert!((later.stage_time_s.expect("t") - progress - 1.0).abs() < 0.03);
    let last = seek_to(&r, &later, Seek::End);
    assert!(matches!(last.source, Source::Replay { time_s, end_s, .. } if time_s == end_s));
    assert_eq!(seek_to(&r, &last, Seek::By(10.0)), last);
    let first = seek_to(&r, &last, Seek::Start);
    assert!(first.stage.is_none() || first.stage.as_deref() == Some("preflight"));

    // At the end: on the skids, the run succeeded, every stage done.
    assert!(!last.running);
    let resting = last.limits.resting_gap_m;
    for m in &last.magnets {
        assert!(m.gap_m.mid().expect("gap") > resting - 1e-3, "{m:?}");
    }
    assert!(last
        .last_run
        .as_deref()
        .is_some_and(|l| l.contains("succeeded")));
    assert!(last
        .stages
        .iter()
        .all(|s| matches!(s.state, StageState::Completed { .. })));
    let shown = for_snapshot(last);
    let b = render(160, 48, |f| views::draw(f, &shown));
    assert!(
        text(&b).contains("last run    six-decentralized: succeeded"),
        "{}",
        text(&b)
    );
    let b = render(160, 48, |f| {
        let area = f.area();
        stages::render(f, area, &shown)
    });
    check_snapshot("replay_end_stages_160x48", &b);
}

#[test]
fn a_file_that_is_not_a_log_is_refused_with_its_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("notes.mcap");
    std::fs::write(&p, b"not an mcap file").expect("write");
    let e = Replay::open(&p).unwrap_err();
    assert!(e.contains("notes.mcap"), "{e}");
    let missing = dir.path().join("missing.mcap");
    let e = Replay::open(&missing).unwrap_err();
    assert!(
        e.contains("cannot read") && e.contains("missing.mcap"),
        "{e}"
    );
}

/// A log cut short, as `kill -9` or a power loss leaves it (no summary, a
/// chunk cut in half), replays up to its last whole chunk: the same
/// windows as the whole log's up to there.
#[test]
fn a_log_cut_short_replays_up_to_its_last_whole_chunk() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut opts = maglevd::RunOptions::new("six-decentralized");
    opts.log_dir = Some(dir.path().to_path_buf());
    let report = maglevd::run(&opts, None).expect("the run starts");
    let bytes = std::fs::read(&report.log_path).unwrap();
    let whole = Replay::open(&report.log_path).expect("the whole log");
    for fraction in [0.3, 0.6, 0.9] {
        let cut = dir.path().join(format!("cut-{fraction}.mcap"));
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * fraction) as usize]).unwrap();
        let r = Replay::open(&cut).unwrap_or_else(|e| panic!("{fraction}: {e}"));
        println!(
            "cut at {:.0} %: replays {:.2} s of {:.2} s",
            fraction * 100.0,
            r.end_s,
            whole.end_s
        );
        assert!(
            r.end_s > 0.0 && r.end_s < whole.end_s,
            "{fraction}: {}",
            r.end_s
        );
        assert!(r.summary.is_none(), "the summary is written last");
        let t = r.end_s * 0.9;
        assert_eq!(
            r.state_at(t).magnets,
            whole.state_at(t).magnets,
            "{fraction}"
        );
    }
}
