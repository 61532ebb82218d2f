//! CSV and TensorBoard event-file writers.

use gbc_rl::logging::CsvLogger;
use gbc_rl::logging::tfevents::{EventWriter, crc32c, masked_crc32c, read_scalars};

#[test]
fn crc32c_check_value() {
    // The CRC-32C check value of "123456789" (RFC 3720, appendix B.4).
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(b""), 0);
    assert_eq!(masked_crc32c(b""), 0xa282_ead8);
}

#[test]
fn event_file_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    w.add_scalar("Loss/value_function", 0.25, 1).unwrap();
    w.add_scalar("Train/mean_reward", -12.5, 2).unwrap();
    w.flush().unwrap();
    let name = w.path().file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.starts_with("events.out.tfevents."));
    let s = read_scalars(w.path()).unwrap();
    assert_eq!(
        s,
        vec![
            (1, "Loss/value_function".to_string(), 0.25),
            (2, "Train/mean_reward".to_string(), -12.5)
        ]
    );
    // A flipped payload byte is caught by the CRC.
    let mut bytes = std::fs::read(w.path()).unwrap();
    let last = bytes.len() - 6;
    bytes[last] ^= 0xff;
    let bad = dir.path().join("bad");
    std::fs::write(&bad, bytes).unwrap();
    assert!(read_scalars(&bad).is_err());
}

#[test]
fn csv_header_from_first_row() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.csv");
    let mut c = CsvLogger::create(&p).unwrap();
    c.write_row(&[("iteration".into(), 1.0), ("a,b".into(), 0.5)])
        .unwrap();
    c.write_row(&[("iteration".into(), 2.0), ("new".into(), 3.0)])
        .unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert_eq!(text, "iteration,\"a,b\"\n1,0.5\n2,\n");
}
