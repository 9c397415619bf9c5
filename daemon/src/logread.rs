//! Reading a run's MCAP log whatever state it was left in: finalized (the
//! summary and its indexes), or cut short by `kill -9`, a power loss or a
//! full disk, up to its last complete record (a chunk is whole or not at
//! all). Every tool reads logs through here: the console's replay, `maglevd
//! log recover` ([`recover`]: a finalized copy), the tests.
//!
//! A log is appended to in order, so what a crash leaves is a run of whole
//! records and then, perhaps, the start of one more: [`extent`] finds
//! where the whole ones end from the records' headers alone (opcode and
//! length), and a reader stops there, or at the first chunk that does not
//! decode (a power loss may leave zeros in place of the last data).

use std::collections::BTreeMap;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::{op, Metadata, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReaderOptions};
use mcap::sans_io::LinearReader as SansIoReader;
use mcap::{Compression, WriteOptions};

/// How much of a log holds whole records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Extent {
    /// The bytes up to the end of the last whole record.
    pub complete_bytes: u64,
    pub file_bytes: u64,
    /// It ends with its footer and end magic: its writer finished it.
    pub finalized: bool,
}

/// The end of the last whole record of the log in `r`, from the records'
/// headers; an error when it is not an MCAP file at all.
pub fn extent<R: Read + Seek>(r: &mut R) -> io::Result<Result<Extent, String>> {
    let file_bytes = r.seek(SeekFrom::End(0))?;
    r.seek(SeekFrom::Start(0))?;
    let mut magic = [0u8; 8];
    if r.read_exact(&mut magic).is_err() || magic != mcap::MAGIC {
        return Ok(Err(
            "not an MCAP log (it does not start with the MCAP magic)".into(),
        ));
    }
    let mut pos = 8u64;
    let mut finalized = false;
    loop {
        let mut head = [0u8; 9];
        if r.seek(SeekFrom::Start(pos)).is_err() || r.read_exact(&mut head).is_err() {
            break;
        }
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        // Zeros (a power loss's unwritten blocks) or noise: no record.
        if !(op::HEADER..=op::DATA_END).contains(&opcode) {
            break;
        }
        let Some(end) = (pos + 9).checked_add(len).filter(|e| *e <= file_bytes) else {
            break;
        };
        if opcode == op::CHUNK && !plausible_chunk(r, pos + 9, len)? {
            break;
        }
        if opcode == op::FOOTER {
            let mut tail = [0u8; 8];
            r.seek(SeekFrom::Start(end))?;
            if end + 8 == file_bytes && r.read_exact(&mut tail).is_ok() && tail == mcap::MAGIC {
                finalized = true;
                pos = file_bytes;
            }
            break;
        }
        pos = end;
    }
    Ok(Ok(Extent {
        complete_bytes: pos,
        file_bytes,
        finalized,
    }))
}

/// The most a chunk may claim to inflate to, per byte it holds: more is
/// damage (a reader would try to allocate it). zstd's best on the
/// samples is about 10; the writer's chunks are a few MiB.
const MAX_INFLATION: u64 = 256;

/// Whether the chunk whose body (`len` bytes) starts at `body` claims an
/// uncompressed size a reader can allocate.
fn plausible_chunk<R: Read + Seek>(r: &mut R, body: u64, len: u64) -> io::Result<bool> {
    // message_start_time, message_end_time, uncompressed_size.
    let mut head = [0u8; 24];
    r.seek(SeekFrom::Start(body))?;
    if len < 24 || r.read_exact(&mut head).is_err() {
        return Ok(false);
    }
    let uncompressed = u64::from_le_bytes(head[16..24].try_into().expect("8 bytes"));
    Ok(uncompressed <= len.saturating_mul(MAX_INFLATION).saturating_add(1 << 20))
}

/// A log in memory, read as far as it is whole.
pub struct Log<'a> {
    bytes: &'a [u8],
    pub extent: Extent,
}

/// What a read through a log found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadEnd {
    pub messages: u64,
    /// Why the read stopped before the whole records' end (a chunk that
    /// does not decode, or whose checksum is wrong), if it did.
    pub stopped: Option<String>,
}

/// One message as a log holds it.
#[derive(Debug, Clone, Copy)]
pub struct LogMessage<'m> {
    pub topic: &'m str,
    pub sequence: u32,
    pub log_time: u64,
    pub data: &'m [u8],
}

impl<'a> Log<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, String> {
        let extent = extent(&mut io::Cursor::new(bytes)).map_err(|e| e.to_string())??;
        Ok(Self { bytes, extent })
    }

    /// The whole records (all of a finalized log).
    fn whole(&self) -> &'a [u8] {
        &self.bytes[..self.extent.complete_bytes as usize]
    }

    /// Every record in file order, inside the chunks too (`flatten`) or
    /// with the chunks whole, until `f` says stop or a record is damaged
    /// (then why). No record may claim more than the file holds, so a
    /// damaged length never makes the reader allocate it; chunks' checksums
    /// are checked.
    fn walk(&self, flatten: bool, mut f: impl FnMut(Record<'_>) -> bool) -> Option<String> {
        let whole = self.whole();
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(!self.extent.finalized)
            .with_emit_chunks(!flatten)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(whole.len().max(1 << 20));
        let mut reader = SansIoReader::new_with_options(options);
        let mut rest = whole;
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    match mcap::parse_record(opcode, data) {
                        Ok(r) => {
                            if !f(r) {
                                return None;
                            }
                        }
                        Err(e) => return Some(e.to_string()),
                    }
                }
                // The whole records end where a cut log does: no more data.
                Err(mcap::McapError::UnexpectedEof)
                    if rest.is_empty() && !self.extent.finalized =>
                {
                    return None
                }
                Err(e) => return Some(e.to_string()),
            }
        }
        None
    }

    /// Every message in file order, up to the first damaged chunk.
    pub fn for_each_message(&self, mut f: impl FnMut(LogMessage<'_>)) -> ReadEnd {
        let mut topics: BTreeMap<u16, String> = BTreeMap::new();
        let mut messages = 0u64;
        let stopped = self.walk(true, |r| {
            match r {
                Record::Channel(c) => {
                    topics.insert(c.id, c.topic);
                }
                Record::Message { header, data } => {
                    messages += 1;
                    f(LogMessage {
                        topic: topics.get(&header.channel_id).map_or("", String::as_str),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        data: &data,
                    });
                }
                _ => {}
            }
            true
        });
        ReadEnd { messages, stopped }
    }

    /// Every record outside and inside the chunks, in file order, up to the
    /// first damaged one (summary records included in a finalized log).
    pub fn for_each_record(&self, mut f: impl FnMut(Record<'_>)) -> Option<String> {
        self.walk(true, |r| {
            f(r);
            true
        })
    }

    /// The attachments: (name, data), in file order.
    pub fn attachments(&self) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        self.top_level(|r| {
            if let Record::Attachment { header, data, .. } = r {
                out.push((header.name, data.into_owned()));
            }
        });
        out
    }

    /// The metadata records, in file order.
    pub fn metadata(&self) -> Vec<Metadata> {
        let mut out = Vec::new();
        self.top_level(|r| {
            if let Record::Metadata(m) = r {
                out.push(m);
            }
        });
        out
    }

    /// The records outside chunks (attachments and metadata never are in
    /// one), up to the data's end.
    fn top_level(&self, mut f: impl FnMut(Record<'_>)) {
        self.walk(false, |r| match r {
            Record::DataEnd(_) => false,
            r => {
                f(r);
                true
            }
        });
    }
}

/// What [`recover`] made.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    pub extent: Extent,
    pub messages: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    pub stopped: Option<String>,
}

/// Writes a finalized copy of the log at `input` to `output` (which must
/// not exist): every whole record up to the first damaged one, with a
/// summary, its indexes and statistics, and a `maglevd.recovered`
/// metadata record saying what was kept.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, String> {
    let name = |p: &Path| p.display().to_string();
    let bytes = std::fs::read(input).map_err(|e| format!("cannot read {}: {e}", name(input)))?;
    let log = Log::new(&bytes).map_err(|e| format!("{}: {e}", name(input)))?;
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| format!("cannot create {}: {e}", name(output)))?;
    let mut profile = String::new();
    let mut library = String::new();
    log.top_level(|r| {
        if let Record::Header(h) = r {
            profile = h.profile;
            library = h.library;
        }
    });
    let mut w = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .profile(profile)
        .library(format!(
            "maglevd {} log recover (written by {library})",
            env!("CARGO_PKG_VERSION")
        ))
        .create(io::BufWriter::new(file))
        .map_err(|e| format!("{}: {e}", name(output)))?;
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut messages = 0u64;
    let mut failed: Option<String> = None;
    let stopped = log.for_each_record(|r| {
        if failed.is_some() {
            return;
        }
        let done = match r {
            Record::Schema { header, data } => w
                .add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                .map(|_| ()),
            Record::Channel(c) => {
                topics.insert(c.id, c.topic.clone());
                w.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )
                .map(|_| ())
            }
            Record::Message { header, data } => {
                messages += 1;
                if let Some(t) = topics.get(&header.channel_id) {
                    *counts.entry(t.clone()).or_default() += 1;
                }
                w.write_to_known_channel(&header, &data)
            }
            Record::Attachment { header, data, .. } => w.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            }),
            Record::Metadata(m) => w.write_metadata(&m),
            _ => Ok(()),
        };
        if let Err(e) = done {
            failed = Some(e.to_string());
        }
    });
    let mut note = BTreeMap::new();
    note.insert("from".to_string(), name(input));
    note.insert("file_bytes".to_string(), log.extent.file_bytes.to_string());
    note.insert(
        "complete_bytes".to_string(),
        log.extent.complete_bytes.to_string(),
    );
    note.insert(
        "was_finalized".to_string(),
        log.extent.finalized.to_string(),
    );
    note.insert("messages".to_string(), messages.to_string());
    note.insert(
        "stopped".to_string(),
        stopped.clone().unwrap_or_else(|| "no".into()),
    );
    let written = failed
        .map_or(Ok(()), Err)
        .and_then(|()| {
            w.write_metadata(&Metadata {
                name: "maglevd.recovered".into(),
                metadata: note,
            })
            .map_err(|e| e.to_string())
        })
        .and_then(|()| w.finish().map(|_| ()).map_err(|e| e.to_string()));
    if let Err(e) = written {
        drop(w);
        let _ = std::fs::remove_file(output);
        return Err(format!("{}: {e}", name(output)));
    }
    drop(w);
    Ok(Recovered {
        extent: log.extent,
        messages,
        topics: counts,
        stopped,
    })
}

/// The 50 bytes that end a log without a summary: a data end record, a
/// footer naming no summary, the end magic. A log cut back to its last
/// whole record and given these is a valid MCAP file that any reader
/// (the official Python one's `make_reader` too) reads from the start.
pub fn end_marker() -> Vec<u8> {
    let mut v = Vec::with_capacity(50);
    v.push(op::DATA_END);
    v.extend_from_slice(&4u64.to_le_bytes());
    v.extend_from_slice(&0u32.to_le_bytes());
    v.push(op::FOOTER);
    v.extend_from_slice(&20u64.to_le_bytes());
    v.extend_from_slice(&[0u8; 20]);
    v.extend_from_slice(mcap::MAGIC);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small log of `n` messages in chunks of about 1 KiB.
    pub(crate) fn small_log(n: u32) -> Vec<u8> {
        let mut buf = io::Cursor::new(Vec::new());
        {
            let mut w = WriteOptions::new()
                .compression(Some(Compression::Zstd))
                .chunk_size(Some(1024))
                .create(&mut buf)
                .unwrap();
            let s = w.add_schema("t", "jsonschema", b"{}").unwrap();
            let c = w.add_channel(s, "/t", "json", &BTreeMap::new()).unwrap();
            w.attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: "params:x.toml".into(),
                media_type: "application/toml".into(),
                data: std::borrow::Cow::Borrowed(b"a = 1"),
            })
            .unwrap();
            for k in 0..n {
                let data = format!(
                    "{{\"k\":{k},\"pad\":\"{}\"}}",
                    "x".repeat((k % 37) as usize)
                );
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: c,
                        sequence: k,
                        log_time: u64::from(k) + 1,
                        publish_time: u64::from(k) + 1,
                    },
                    data.as_bytes(),
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        buf.into_inner()
    }

    fn sequences(log: &Log) -> Vec<u32> {
        let mut seq = Vec::new();
        log.for_each_message(|m| seq.push(m.sequence));
        seq
    }

    #[test]
    fn a_log_cut_anywhere_reads_its_whole_chunks_in_order() {
        let bytes = small_log(400);
        let full = Log::new(&bytes).unwrap();
        assert!(full.extent.finalized);
        assert_eq!(sequences(&full), (0..400).collect::<Vec<_>>());
        let mut seen = std::collections::BTreeSet::new();
        for cut in (9..bytes.len()).step_by(97) {
            let log = Log::new(&bytes[..cut]).unwrap();
            assert!(!log.extent.finalized);
            let s = sequences(&log);
            // A prefix of the messages, whatever was cut.
            assert_eq!(s, (0..s.len() as u32).collect::<Vec<_>>(), "cut at {cut}");
            seen.insert(s.len());
            assert!(s.is_empty() || log.attachments().len() == 1, "cut at {cut}");
        }
        assert!(seen.len() > 5, "{seen:?}");
        assert!(Log::new(b"not a log").is_err());
    }

    #[test]
    fn zeros_in_place_of_the_last_data_end_the_read_there() {
        let bytes = small_log(400);
        let mut damaged = bytes[..bytes.len() / 2].to_vec();
        damaged.extend(std::iter::repeat_n(0u8, 4096));
        let log = Log::new(&damaged).unwrap();
        let s = sequences(&log);
        assert!(!s.is_empty() && s.len() < 400);
    }

    #[test]
    fn a_recovered_copy_is_finalized_with_every_whole_message() {
        let dir = tempfile::tempdir().unwrap();
        let bytes = small_log(400);
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let out = dir.path().join("out.mcap");
        let r = recover(&cut, &out).unwrap();
        let copy = std::fs::read(&out).unwrap();
        let summary = mcap::Summary::read(&copy).unwrap().expect("a summary");
        assert_eq!(summary.stats.as_ref().unwrap().message_count, r.messages);
        assert!(!summary.chunk_indexes.is_empty());
        let log = Log::new(&copy).unwrap();
        assert!(log.extent.finalized);
        assert_eq!(sequences(&log).len() as u64, r.messages);
        assert!(log.metadata().iter().any(|m| m.name == "maglevd.recovered"));
        assert_eq!(log.attachments().len(), 1);
        assert!(recover(&cut, &out).unwrap_err().contains("cannot create"));
    }

    #[test]
    fn the_end_marker_makes_a_cut_log_a_valid_file() {
        let bytes = small_log(400);
        let cut = Log::new(&bytes[..bytes.len() / 2])
            .unwrap()
            .extent
            .complete_bytes as usize;
        let mut sealed = bytes[..cut].to_vec();
        sealed.extend(end_marker());
        let log = Log::new(&sealed).unwrap();
        assert!(log.extent.finalized);
        let strict: Vec<u32> = mcap::MessageStream::new(&sealed)
            .unwrap()
            .map(|m| m.unwrap().sequence)
            .collect();
        assert_eq!(strict, sequences(&Log::new(&bytes[..cut]).unwrap()));
    }

    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10_000))]

        /// Any log cut and damaged anywhere reads without a panic.
        #[test]
        fn a_damaged_log_never_panics_a_reader(
            cut in 0usize..6000,
            flips in prop::collection::vec((0usize..6000, any::<u8>()), 0..4),
        ) {
            thread_local!(static LOG: Vec<u8> = small_log(120));
            let mut bytes = LOG.with(|l| l.clone());
            bytes.truncate(cut.min(bytes.len()));
            for (at, b) in flips {
                if let Some(x) = bytes.get_mut(at) {
                    *x ^= b;
                }
            }
            if let Ok(log) = Log::new(&bytes) {
                let end = log.for_each_message(|_| {});
                prop_assert!(end.messages <= 120);
                let _ = log.attachments();
                let _ = log.metadata();
                log.for_each_record(|_| {});
            }
        }
    }
}
