//! Property tests of the exploration-server protocol: the framing (JSON lines, binary
//! payloads) in both directions and the JSON parts (headers, setup configurations, versions),
//! fed random bytes and valid streams damaged by `safenav_fuzzkit::mutated`. Never a panic,
//! the readers' buffers under their cap after every push, and progress: after any input, a
//! flush brings the reader back in sync. Depth: `SAFENAV_FUZZ_CASES` (see `safenav-fuzzkit`;
//! the default is the short CI count).

use proptest::prelude::*;
use safenav_a121::protocol::*;
use safenav_fuzzkit::{chunks, config, cuts, mutated};

/// Cases per property in CI (debug build, a few seconds each: the flush after every case
/// pushes 64 KiB).
const CI: u32 = 400;

/// Most bytes a [`MessageReader`] may hold between pushes: an incomplete line (≤ MAX_LINE)
/// or an incomplete payload (< MAX_PAYLOAD).
const READER_CAP: usize = if MAX_LINE > MAX_PAYLOAD { MAX_LINE } else { MAX_PAYLOAD };

fn prf() -> impl Strategy<Value = Prf> {
    proptest::sample::select(vec![Prf::Mhz19_5, Prf::Mhz15_6, Prf::Mhz13_0, Prf::Mhz8_7, Prf::Mhz6_5, Prf::Mhz5_2])
}

fn idle() -> impl Strategy<Value = IdleState> {
    proptest::sample::select(vec![IdleState::DeepSleep, IdleState::Sleep, IdleState::Ready])
}

/// Any subsweep the JSON can carry: each number small (so valid configurations come up),
/// anywhere in its type, or at its extreme.
fn subsweep() -> impl Strategy<Value = Subsweep> {
    (
        (
            prop_oneof![0i32..400, any::<i32>(), Just(i32::MIN)],
            prop_oneof![1u32..200, any::<u32>(), Just(u32::MAX)],
            prop_oneof![
                proptest::sample::select(vec![1u32, 2, 3, 4, 6, 8, 12, 24, 48]),
                any::<u32>(),
                Just(u32::MAX / 24 * 24)
            ],
            prop_oneof![1u8..=5, any::<u8>()],
            prop_oneof![1u32..64, any::<u32>()],
            prop_oneof![0u32..24, any::<u32>()],
        ),
        any::<(bool, bool, bool)>(),
        prf(),
        proptest::option::of(any::<bool>()),
    )
        .prop_map(
            |((start_point, num_points, step_length, profile, hwaas, receiver_gain), (tx, lb, pe), prf, iq)| Subsweep {
                start_point,
                num_points,
                step_length,
                profile,
                hwaas,
                receiver_gain,
                enable_tx: tx,
                enable_loopback: lb,
                phase_enhancement: pe,
                prf,
                iq_imbalance_compensation: iq,
            },
        )
}

fn sensor_config() -> impl Strategy<Value = SensorConfig> {
    let rate = prop_oneof![0.0f64..100.0, any::<f64>()];
    (
        rate.clone(),
        rate,
        any::<(bool, bool)>(),
        idle(),
        idle(),
        prop_oneof![1u32..8, any::<u32>()],
        proptest::collection::vec(subsweep(), 0..6),
    )
        .prop_map(|(sweep_rate, frame_rate, (c, d), fi, si, sweeps_per_frame, subsweeps)| SensorConfig {
            sweep_rate,
            frame_rate,
            continuous_sweep_mode: c,
            double_buffering: d,
            inter_frame_idle_state: fi,
            inter_sweep_idle_state: si,
            sweeps_per_frame,
            subsweeps,
        })
}

fn result_info() -> impl Strategy<Value = ResultInfo> {
    any::<(u32, bool, bool, bool, i32)>().prop_map(|(tick, s, f, c, temperature)| ResultInfo {
        tick,
        data_saturated: s,
        frame_delayed: f,
        calibration_needed: c,
        temperature,
    })
}

fn text() -> impl Strategy<Value = String> {
    prop_oneof!["[a-z ]{0,12}", any::<String>()]
}

/// Any server message the codec can encode.
fn response() -> impl Strategy<Value = Response> {
    prop_oneof![
        Just(Response::Start),
        Just(Response::Stop),
        proptest::option::of(text()).prop_map(|message| Response::Ok { message }),
        text().prop_map(Response::Error),
        (text(), any::<i64>(), text(), text()).prop_map(|(level, timestamp, module, log)| Response::Log(LogMessage {
            level,
            timestamp,
            module,
            log
        })),
        (text(), any::<u32>(), any::<u64>(), proptest::option::of(text())).prop_map(|(v, n, t, hw)| {
            Response::SystemInfo(SystemInfo {
                rss_version: format!("a121-v{v}"),
                sensor: "a121".into(),
                sensor_count: n,
                ticks_per_second: t,
                hw,
                max_baudrate: None,
            })
        }),
        proptest::collection::vec((any::<bool>(), proptest::option::of(text())), 0..4).prop_map(|s| {
            Response::SensorInfo(s.into_iter().map(|(connected, serial)| SensorInfo { connected, serial }).collect())
        }),
        (sensor_config(), any::<i32>(), any::<u32>()).prop_map(|(cfg, t, tick_period)| {
            // Layout of a config the sensor accepted (what a server reports), or of the default.
            let cfg = if cfg.validate().is_ok() { cfg } else { SensorConfig::default() };
            Response::Metadata { tick_period, metadata: vec![vec![Metadata::for_config(&cfg, t, 1000.0)]] }
        }),
        (result_info(), proptest::collection::vec(any::<(i16, i16)>(), 0..300))
            .prop_map(|(i, iq)| Response::Result { info: vec![vec![i]], payload: encode_iq(&iq) }),
    ]
}

fn server_stream() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(response(), 0..8).prop_map(|rs| rs.iter().flat_map(Response::encode).collect())
}

fn command() -> impl Strategy<Value = Command> {
    prop_oneof![
        Just(Command::GetSystemInfo),
        Just(Command::GetSensorInfo),
        Just(Command::StartStreaming),
        Just(Command::StopStreaming),
        any::<u32>().prop_map(Command::SetUartBaudrate),
        (any::<u32>(), sensor_config()).prop_map(|(sensor_id, config)| Command::Setup { sensor_id, config }),
    ]
}

fn finite(c: Command) -> Command {
    match c {
        Command::Setup { sensor_id, mut config } => {
            // serde_json's default float parser may miss the last bit of a long mantissa:
            // rates with a few digits, as a client writes them, come back exactly.
            for r in [&mut config.sweep_rate, &mut config.frame_rate] {
                *r = if r.is_finite() { (r.clamp(-1e6, 1e6) * 1000.0).round() / 1000.0 } else { 0.0 };
            }
            Command::Setup { sensor_id, config }
        }
        c => c,
    }
}

fn client_stream() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(command(), 0..6).prop_map(|cs| cs.iter().flat_map(Command::encode).collect())
}

/// What a server must do with a configuration: check it without panicking, and when it
/// passes, its layout fits the sensor's buffer and agrees with its own metadata.
fn check_config(cfg: &SensorConfig) -> Result<(), TestCaseError> {
    if cfg.validate().is_ok() {
        prop_assert!(cfg.frame_data_length() <= BUFFER_SAMPLES as u64);
        let m = Metadata::for_config(cfg, 20, 1000.0);
        prop_assert_eq!(m.check(cfg), Ok(()));
        prop_assert_eq!(m.frame_data_length as u64, cfg.frame_data_length());
    }
    Ok(())
}

/// Feeds the server's bytes to a MessageReader, types every message, and checks the cap
/// after every push. Then the flush: a line end (completes any partial line, which may be a
/// header announcing a payload), a full payload's worth of blanks (completes any payload in
/// flight; the rest is a blank line), a line end, and a `stop`: it must come out as the last
/// message, with nothing left buffered, whatever came before.
fn check_server_bytes(bytes: &[u8], cuts: &[usize]) -> Result<Vec<Response>, TestCaseError> {
    fn type_all(msgs: Vec<Result<Message, ProtocolError>>, got: &mut Vec<Response>) -> Result<(), TestCaseError> {
        for m in msgs {
            let Ok(m) = m else { continue };
            let size = m.header.get("payload_size").and_then(|s| s.as_u64()).unwrap_or(0);
            prop_assert_eq!(m.payload.len() as u64, size);
            prop_assert!(m.payload.len() <= MAX_PAYLOAD);
            if let Ok(resp) = Response::decode(m) {
                if let Response::Result { payload, .. } = &resp {
                    let _ = decode_iq(payload);
                }
                got.push(resp);
            }
        }
        Ok(())
    }
    let mut r = MessageReader::default();
    let mut got = Vec::new();
    for chunk in chunks(bytes, cuts) {
        let msgs = r.push(chunk);
        type_all(msgs, &mut got)?;
        prop_assert!(r.buffered() <= READER_CAP, "MessageReader holds {} bytes", r.buffered());
    }
    let before = got.len();
    let mut flush = vec![b'\n'];
    flush.extend(std::iter::repeat_n(b' ', MAX_PAYLOAD));
    flush.push(b'\n');
    flush.extend(Response::Stop.encode());
    for chunk in flush.chunks(4096) {
        let msgs = r.push(chunk);
        type_all(msgs, &mut got)?;
        prop_assert!(r.buffered() <= READER_CAP);
    }
    prop_assert!(got.len() > before, "nothing came out after the flush");
    prop_assert_eq!(got.last(), Some(&Response::Stop));
    prop_assert_eq!(r.buffered(), 0);
    got.pop();
    Ok(got)
}

/// Feeds the client's bytes to a CommandReader (the server side) and checks every setup.
/// Then a line end and `stop_streaming`: the last command must be that one.
fn check_client_bytes(bytes: &[u8], cuts: &[usize]) -> Result<Vec<Command>, TestCaseError> {
    let mut c = CommandReader::default();
    let mut got = Vec::new();
    let mut flush = b"\n".to_vec();
    flush.extend(Command::StopStreaming.encode());
    for chunk in chunks(bytes, cuts).chain([&flush[..]]) {
        for cmd in c.push(chunk).into_iter().flatten() {
            if let Command::Setup { config, .. } = &cmd {
                check_config(config)?;
            }
            got.push(cmd);
        }
    }
    prop_assert_eq!(got.pop(), Some(Command::StopStreaming));
    Ok(got)
}

proptest! {
    #![proptest_config(config(CI))]

    #[test]
    fn random_bytes_never_panic_and_stay_bounded(bytes in proptest::collection::vec(any::<u8>(), 0..4096), cuts in cuts(512)) {
        check_server_bytes(&bytes, &cuts)?;
        check_client_bytes(&bytes, &cuts)?;
    }

    #[test]
    fn damaged_server_streams(bytes in mutated(server_stream()), cuts in cuts(512)) {
        check_server_bytes(&bytes, &cuts)?;
    }

    #[test]
    fn damaged_client_streams(bytes in mutated(client_stream()), cuts in cuts(512)) {
        check_client_bytes(&bytes, &cuts)?;
    }

    /// Undamaged streams come out whole, however they are cut.
    #[test]
    fn valid_streams_decode_whole(rs in proptest::collection::vec(response(), 0..6), cs in proptest::collection::vec(command(), 0..6), cuts in cuts(400)) {
        let bytes: Vec<u8> = rs.iter().flat_map(Response::encode).collect();
        prop_assert_eq!(check_server_bytes(&bytes, &cuts)?, rs);
        // JSON has no NaN or infinity: a setup carries finite rates, of a few digits.
        let cs: Vec<Command> = cs.into_iter().map(finite).collect();
        let bytes: Vec<u8> = cs.iter().flat_map(Command::encode).collect();
        prop_assert_eq!(check_client_bytes(&bytes, &cuts)?, cs);
    }

    /// Any numbers a setup can carry: validation never panics (no overflow), and what it
    /// accepts the sensor can hold.
    #[test]
    fn any_sensor_config_validates_without_panic(cfg in sensor_config()) {
        check_config(&cfg)?;
    }

    /// Any version text: an error or a version that prints and parses back to itself.
    #[test]
    fn any_rss_version(s in prop_oneof![any::<String>(), "a121-v[0-9]{1,3}\\.[0-9]{1,3}\\.[0-9]{0,3}.{0,6}"],
                       edits in safenav_fuzzkit::edits()) {
        let damaged = String::from_utf8_lossy(&safenav_fuzzkit::apply(&edits, b"a121-v1.9.1.dev84".to_vec())).into_owned();
        for s in [s, damaged] {
            if let Ok(v) = RssVersion::parse(&s) {
                prop_assert_eq!(RssVersion::parse(&v.to_string()), Ok(v));
            }
        }
    }
}

proptest! {
    // Each case pushes up to 3 × MAX_LINE bytes: a tenth of the knob's cases (40 in CI).
    #![proptest_config(safenav_fuzzkit::scaled(CI, 10))]

    /// Lines longer than MAX_LINE, in any chunking: bounded, one error per long line, and
    /// the stream after it is read again.
    #[test]
    fn over_long_lines_are_bounded(runs in proptest::collection::vec((1usize..3 * MAX_LINE, any::<bool>()), 1..4), cut in 512usize..20_000) {
        let mut bytes = Vec::new();
        let mut long = 0;
        for (len, ends) in runs {
            bytes.extend(std::iter::repeat_n(b'x', len));
            if ends {
                bytes.push(b'\n');
            }
        }
        for line in bytes.split(|&b| b == b'\n') {
            long += usize::from(line.len() > MAX_LINE);
        }
        let mut r = MessageReader::default();
        let mut too_long = 0;
        for chunk in bytes.chunks(cut) {
            too_long += r.push(chunk).iter().filter(|m| matches!(m, Err(ProtocolError::LineTooLong { .. }))).count();
            prop_assert!(r.buffered() <= READER_CAP);
        }
        let tail = r.push(b"\n{\"status\":\"stop\"}\n");
        too_long += tail.iter().filter(|m| matches!(m, Err(ProtocolError::LineTooLong { .. }))).count();
        prop_assert_eq!(too_long, long);
        prop_assert!(matches!(tail.last(), Some(Ok(m)) if Response::decode(m.clone()) == Ok(Response::Stop)));
    }
}
