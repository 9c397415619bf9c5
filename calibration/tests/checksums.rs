//! The SHA-256 recorded with every file a run reads.

use maglev_calibration::{read_toml, sha256_hex, Loaded};

#[test]
fn sha256_of_known_strings_matches_the_published_vectors() {
    // FIPS 180-2 test vectors.
    assert_eq!(
        sha256_hex(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert_eq!(
        sha256_hex(b""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        sha256_hex(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
    );
}

#[test]
fn read_toml_records_the_checksum_of_the_bytes_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.toml");
    let text = "answer = 42\n";
    std::fs::write(&path, text).unwrap();
    let loaded: Loaded<toml::Table> = read_toml(&path).unwrap();
    assert_eq!(loaded.sha256_hex, sha256_hex(text.as_bytes()));
    assert_eq!(loaded.path, path);
    assert_eq!(loaded.value["answer"].as_integer(), Some(42));
}
