//! The stop signals of a deploy session (`runtime::stop_signals`): the list, and that each one
//! sets the stop flag instead of its default action (ending or suspending the process).
//! A test binary of its own, since it installs process-wide handlers.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use nix::libc;
use nix::sys::signal::{raise, Signal};
use taps_deploy::runtime;

#[test]
fn the_stop_list_holds_every_catchable_ending_signal_once() {
    let list = runtime::stop_signals();
    for sig in [
        libc::SIGHUP,
        libc::SIGINT,
        libc::SIGQUIT,
        libc::SIGTERM,
        libc::SIGUSR1,
        libc::SIGUSR2,
        libc::SIGALRM,
        libc::SIGTSTP,
        libc::SIGXCPU,
        libc::SIGPWR,
        libc::SIGRTMIN(),
        libc::SIGRTMAX(),
    ] {
        assert!(list.contains(&sig), "{sig} missing from {list:?}");
    }
    // Uncatchable (SIGKILL, SIGSTOP), synchronous faults, or deliberately left alone.
    for sig in [
        libc::SIGKILL,
        libc::SIGSTOP,
        libc::SIGSEGV,
        libc::SIGPIPE,
        libc::SIGTTIN,
        libc::SIGTTOU,
        libc::SIGCHLD,
    ] {
        assert!(!list.contains(&sig), "{sig} must not be in {list:?}");
    }
    let mut sorted = list.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), list.len(), "duplicates in {list:?}");
}

#[test]
fn each_stop_signal_sets_the_flag_and_the_process_goes_on() {
    let flag = runtime::install_signal_flag().expect("every stop signal can be caught");
    for sig in [
        Signal::SIGHUP,
        Signal::SIGUSR1,
        Signal::SIGTSTP,
        Signal::SIGXCPU,
        Signal::SIGTERM,
    ] {
        flag.store(false, Ordering::SeqCst);
        raise(sig).unwrap();
        // Delivered to this thread before `raise` returns; allow for a slow machine anyway.
        let t0 = Instant::now();
        while !flag.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(5) {
            std::thread::yield_now();
        }
        assert!(
            flag.load(Ordering::SeqCst),
            "{sig} did not set the stop flag"
        );
    }
}
