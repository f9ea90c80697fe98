//! The session's messages reach the shell as values, never as prints of their own: the
//! dVRK client hands each of the arm's `warning` events to whoever took its warning stream
//! (the real-time runtime shows them on the console, between the progress lines), in order,
//! keeps at most a fixed number waiting and counts every one.

use intersync::dvrk::codec::{ReportKey, encode_message_event};
use intersync::dvrk::{ArmClient, DvrkConfig, MAX_DATAGRAM};
use intersync::rt::clock::{Clock, MonotonicClock};
use ringbuf::traits::Consumer;
use std::net::UdpSocket;
use std::time::Duration;

fn now() -> u64 {
    MonotonicClock.now_ns()
}

#[test]
fn the_arms_warnings_reach_the_shell_in_order_and_are_all_counted() {
    let streamer = UdpSocket::bind("127.0.0.1:0").unwrap();
    let cfg = DvrkConfig {
        listen: "127.0.0.1:0".into(),
        // Port 0: the client pins the streamer's port at first contact.
        streamer: "127.0.0.1:0".into(),
        ..DvrkConfig::default()
    };
    let mut client = ArmClient::start(&cfg, now).unwrap();
    let counters = client.counter_reader();
    let mut warnings = client.take_warnings();
    let mut buf = [0u8; MAX_DATAGRAM];
    let sent = 40u64;
    for i in 0..sent {
        let n = encode_message_event(
            ReportKey::Warning,
            &format!("joint {i} near its limit"),
            i + 1,
            i as f64,
            &mut buf,
        )
        .unwrap();
        streamer.send_to(&buf[..n], client.local_addr()).unwrap();
        // Unhurried, so that loopback keeps every datagram.
        std::thread::sleep(Duration::from_millis(2));
    }
    let deadline = now() + 5_000_000_000;
    while counters.link().arm_warnings < sent {
        assert!(now() < deadline, "the client did not take every warning");
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut shown = Vec::new();
    while let Some(w) = warnings.try_pop() {
        shown.push(w.as_str().to_string());
    }
    assert!(
        !shown.is_empty() && shown.len() < sent as usize,
        "a bounded number wait for the shell, got {}",
        shown.len()
    );
    let expected: Vec<String> = (0..shown.len())
        .map(|i| format!("joint {i} near its limit"))
        .collect();
    assert_eq!(shown, expected, "the first warnings, in order");
    // What the shell did not take in time is dropped, not queued without bound.
    assert_eq!(counters.link().arm_warnings, sent);
    // A client whose stream was taken keeps none of its own.
    assert!(client.take_warnings().try_pop().is_none());
}
