//! Every view rendered with ratatui's TestBackend at 80x24 and 160x48 from
//! a deterministic state, compared with the checked-in text under
//! `tests/snapshots/` (`UPDATE_SNAPSHOTS=1` rewrites them), and the content
//! that matters checked directly: the colors against the limits, the
//! latched first fault, the e-stop key on every live screen.

mod common;

use common::{check_snapshot, fg_at, find, live_app, render, text};
use maglev_tui::app::{Action, App, Overlay, Source};
use maglev_tui::views::{self, bogie, charts, events, interlocks, loop_health, stages};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::Frame;

const SIZES: [(u16, u16); 2] = [(80, 24), (160, 48)];

type View = fn(&mut Frame, Rect, &App);

const VIEWS: [(&str, View); 8] = [
    ("bogie", bogie::render),
    ("charts", charts::render_all),
    ("chart_gaps", charts::render_gaps),
    ("stages", stages::render),
    ("interlocks", interlocks::render),
    ("events", events::render),
    ("loop_health", loop_health::render),
    ("loop_health_line", loop_health::render_line),
];

#[test]
fn every_view_matches_its_snapshot_at_both_sizes() {
    let app = live_app();
    for (w, h) in SIZES {
        for (name, view) in VIEWS {
            let b = render(w, h, |f| {
                let area = f.area();
                view(f, area, &app)
            });
            check_snapshot(&format!("{name}_{w}x{h}"), &b);
        }
        let b = render(w, h, |f| views::draw(f, &app));
        check_snapshot(&format!("screen_live_{w}x{h}"), &b);
    }
}

#[test]
fn the_overlays_match_their_snapshots_at_both_sizes() {
    let mut app = live_app();
    let overlays = [
        ("help", Overlay::Help),
        (
            "chooser",
            Overlay::Chooser {
                filter: "six-dec".into(),
                selected: 1,
            },
        ),
        (
            "confirm_start",
            Overlay::Confirm(Action::Start("six-decentralized".into())),
        ),
        ("confirm_abort", Overlay::Confirm(Action::Abort)),
    ];
    for (w, h) in SIZES {
        for (name, o) in &overlays {
            app.ui.overlay = o.clone();
            let b = render(w, h, |f| views::draw(f, &app));
            check_snapshot(&format!("overlay_{name}_{w}x{h}"), &b);
        }
    }
}

#[test]
fn the_magnet_below_min_safe_is_red_and_the_others_green() {
    let app = live_app();
    for (w, h) in SIZES {
        let b = render(w, h, |f| views::draw(f, &app));
        assert_eq!(fg_at(&b, "M3 "), Color::Red, "{w}x{h}:\n{}", text(&b));
        assert_eq!(fg_at(&b, "gap 3.50 mm"), Color::Red);
        assert_eq!(fg_at(&b, "M1 "), Color::Green);
        assert_eq!(fg_at(&b, "M6 "), Color::Green);
        // Currents far below the continuous rating.
        assert_eq!(fg_at(&b, "I 12.5 A"), Color::Green);
    }
}

#[test]
fn the_latched_first_fault_the_role_and_the_estop_key_are_on_every_screen() {
    let app = live_app();
    for (w, h) in SIZES {
        let b = render(w, h, |f| views::draw(f, &app));
        let t = text(&b);
        assert!(
            t.contains("first fault gap_below_min_safe"),
            "{w}x{h}:\n{t}"
        );
        let (x, y) = find(&b, "first fault gap_below_min_safe").expect("shown");
        let name = &b[(x + "first fault ".len() as u16, y)];
        assert_eq!((name.fg, name.bg), (Color::White, Color::Red));
        assert!(t.contains("[SPACE] E-STOP"), "{t}");
        assert!(t.contains("OPERATOR | control: you"), "{t}");
        assert!(t.contains("NOW  hold "), "{t}");
    }
}

#[test]
fn a_gap_off_its_setpoint_by_more_than_half_the_hold_limit_is_yellow() {
    let mut app = live_app();
    // 1 mm off a 10 mm setpoint; the six-decentralized hold allows 1.5 mm.
    app.apply_line(&common::window(45_000, "hold", 2.2, |i| {
        if i == 0 {
            0.011
        } else {
            0.010
        }
    }));
    let b = render(160, 48, |f| views::draw(f, &app));
    assert_eq!(fg_at(&b, "gap 11.00 mm"), Color::Yellow, "{}", text(&b));
    assert_eq!(fg_at(&b, "M1 "), Color::Yellow);
    assert_eq!(fg_at(&b, "M2 "), Color::Green);
    assert_eq!(
        fg_at(&b, "M3 "),
        Color::Red,
        "its fault stays latched on the magnet"
    );
}

#[test]
fn space_sends_the_estop_at_once_even_in_a_dialog_and_start_asks_first() {
    use maglev_tui::keys::{on_key, Intent};
    let key = |c| KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE);
    let mut app = live_app();
    app.ui.overlay = Overlay::Confirm(Action::Abort);
    assert_eq!(on_key(&mut app, key(' ')), Intent::Send(Action::EStop));
    app.ui.overlay = Overlay::None;
    assert_eq!(on_key(&mut app, key('p')), Intent::Nothing);
    for c in "six-decentralized".chars() {
        assert_eq!(on_key(&mut app, key(c)), Intent::Nothing);
    }
    // The exact name comes before the names that only contain it.
    assert_eq!(
        on_key(&mut app, KeyEvent::new(KeyCode::Enter, KeyModifiers::NONE)),
        Intent::Nothing
    );
    assert_eq!(
        app.ui.overlay,
        Overlay::Confirm(Action::Start("six-decentralized".into()))
    );
    assert_eq!(on_key(&mut app, key('n')), Intent::Nothing);
    assert_eq!(app.ui.overlay, Overlay::None);
    assert_eq!(on_key(&mut app, key('a')), Intent::Nothing);
    assert_eq!(on_key(&mut app, key('y')), Intent::Send(Action::Abort));
    assert_eq!(
        on_key(&mut app, key('t')),
        Intent::Send(Action::TakeControl)
    );
    // Quitting while holding control of a run asks first.
    assert_eq!(on_key(&mut app, key('q')), Intent::Nothing);
    assert_eq!(app.ui.overlay, Overlay::ConfirmQuit);
    assert_eq!(on_key(&mut app, key('y')), Intent::Quit);
}

#[test]
fn a_flood_of_the_same_event_takes_one_line_with_its_count() {
    let mut app = live_app();
    let before = app.events.len();
    for tick in [45_000u64, 45_010, 45_020] {
        app.apply_line(&common::event(
            tick,
            serde_json::json!({"event": "fault", "fault": "overrun", "reaction": "warn",
                               "magnet": 0, "value": 0.0}),
        ));
    }
    assert_eq!(app.events.len(), before + 1);
    let last = app.events.back().expect("a line");
    assert!(
        last.starts_with("   4.502 s") && last.ends_with("(x3)"),
        "{last}"
    );
}

#[test]
fn between_runs_the_interlock_panel_shows_the_finished_runs_first_fault() {
    let mut app = live_app();
    app.apply_line(&common::event(
        45_000,
        serde_json::json!({"event": "finished", "succeeded": false}),
    ));
    app.interlocks.first_fault = "none".into();
    app.apply_reply(
        "status",
        &serde_json::json!({"v": 1, "ok": true, "you": {"id": 3}, "you_control": true,
            "controller": {"id": 3}, "clients": 1, "run": null, "estop_latched": true,
            "last_run": {"procedure": "six-decentralized", "succeeded": false,
                         "first_fault": "software_estop"}}),
    );
    let b = render(80, 24, |f| views::draw(f, &app));
    let t = text(&b);
    assert!(t.contains("first fault software_estop"), "{t}");
    assert!(t.contains("LATCHED"), "{t}");
}

#[test]
fn the_latch_is_unknown_until_the_server_says_and_again_when_it_goes_away() {
    let mut app = App::new(
        Source::Live {
            address: "unix:/run/maglevd.sock".into(),
            connected: false,
        },
        common::limits(),
    );
    let t = text(&render(160, 48, |f| views::draw(f, &app)));
    assert!(t.contains("e-stop      UNKNOWN"), "{t}");
    assert!(t.contains("DISCONNECTED (reconnecting)"), "{t}");
    app.set_connected(true);
    app.apply_line(&serde_json::json!({"v": 1, "stream": "latch", "estop_latched": true, "latched_by": "estop"}));
    let t = text(&render(160, 48, |f| views::draw(f, &app)));
    assert!(t.contains("LATCHED (k: acknowledge)"), "{t}");
    app.set_connected(false);
    let t = text(&render(160, 48, |f| views::draw(f, &app)));
    assert!(t.contains("UNKNOWN"), "{t}");
}

#[test]
fn an_estop_the_api_does_not_confirm_tells_the_operator_to_press_the_hardware_button() {
    let mut app = live_app();
    app.estop_pressed();
    app.estop_result(Err(
        "cannot connect to /run/maglevd.sock: Connection refused".into(),
    ));
    assert!(app.estop.pending, "still to be sent again");
    for (w, h) in SIZES {
        let t = text(&render(w, h, |f| views::draw(f, &app)));
        assert!(t.contains("PRESS THE HARDWARE E-STOP"), "{w}x{h}:\n{t}");
    }
    app.estop_result(Ok(
        serde_json::json!({"v": 1, "ok": true, "estop": true, "run_stopped": true}),
    ));
    assert!(!app.estop.pending);
    assert_eq!(app.session.estop_latched, Some(true));
    let t = text(&render(160, 48, |f| views::draw(f, &app)));
    assert!(!t.contains("PRESS THE HARDWARE E-STOP"), "{t}");
    assert!(t.contains("E-STOP sent: run stopped"), "{t}");
}
