//! The reference for bench/writer_throughput.py: the raw `mcap` crate writing the messages of a
//! finished khfarm dataset again, with khfarm's writer settings (zstd level 1 on the writing
//! thread, 384 KiB chunks, buffered file, fsync, rename), plus the sha256 khfarm records. The
//! messages are read into memory first; only the writing is timed.
//!
//!     cargo run --release --example raw_mcap_write -- DATASET_DIR
//!
//! Prints one line: `raw_mcap_write: S seconds, B bytes written, M messages`.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Instant;

use sha2::Digest;

struct Message {
    channel: u16,
    log_time: u64,
    sequence: u32,
    data: Vec<u8>,
}

type Schema = (String, String, Vec<u8>);
type Channel = (String, String, Option<usize>);

/// One shard's schemas, channels (topic, encoding, schema index) and messages, in file order.
struct Shard {
    schemas: Vec<Schema>,
    channels: Vec<Channel>,
    messages: Vec<Message>,
}

fn read(path: &std::path::Path) -> Shard {
    let bytes = std::fs::read(path).expect("read shard");
    let mut shard = Shard {
        schemas: Vec::new(),
        channels: Vec::new(),
        messages: Vec::new(),
    };
    let mut channel_index: BTreeMap<u16, u16> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        let next = channel_index.len() as u16;
        let channel = *channel_index.entry(m.channel.id).or_insert_with(|| {
            let schema = m.channel.schema.as_ref().map(|s| {
                shard
                    .schemas
                    .push((s.name.clone(), s.encoding.clone(), s.data.to_vec()));
                shard.schemas.len() - 1
            });
            shard
                .channels
                .push((m.channel.topic.clone(), m.channel.message_encoding.clone(), schema));
            next
        });
        shard.messages.push(Message {
            channel,
            log_time: m.log_time,
            sequence: m.sequence,
            data: m.data.to_vec(),
        });
    }
    shard
}

fn main() {
    let dir = PathBuf::from(std::env::args().nth(1).expect("usage: raw_mcap_write DATASET_DIR"));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).expect("manifest")).expect("json");
    let shards: Vec<Shard> = manifest["shards"]
        .as_array()
        .expect("shards")
        .iter()
        .map(|s| read(&dir.join(s["path"].as_str().expect("path"))))
        .collect();
    let out = std::env::temp_dir().join(format!("khfarm-raw-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&out).unwrap();
    let clock = Instant::now();
    let (mut bytes, mut messages) = (0u64, 0usize);
    for (k, shard) in shards.iter().enumerate() {
        let path = out.join(format!("shard-{k:05}.mcap"));
        let tmp = out.join(format!(".shard-{k:05}.mcap.tmp"));
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .chunk_size(Some(384 << 10));
        let file = std::fs::File::create(&tmp).unwrap();
        let mut writer = mcap::Writer::with_options(BufWriter::new(file), options).unwrap();
        let schema_ids: Vec<u16> = shard
            .schemas
            .iter()
            .map(|(name, encoding, data)| writer.add_schema(name, encoding, data).unwrap())
            .collect();
        let channel_ids: Vec<u16> = shard
            .channels
            .iter()
            .map(|(topic, encoding, schema)| {
                let schema = schema.map_or(0, |s| schema_ids[s]);
                writer.add_channel(schema, topic, encoding, &BTreeMap::new()).unwrap()
            })
            .collect();
        for m in &shard.messages {
            let header = mcap::records::MessageHeader {
                channel_id: channel_ids[m.channel as usize],
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.log_time,
            };
            writer.write_to_known_channel(&header, &m.data).unwrap();
            messages += 1;
        }
        writer.finish().unwrap();
        let mut file = writer.into_inner().into_inner().unwrap();
        file.flush().unwrap();
        file.sync_all().unwrap();
        drop(file);
        let written = std::fs::read(&tmp).unwrap();
        bytes += written.len() as u64;
        std::hint::black_box(sha2::Sha256::digest(&written));
        std::fs::rename(&tmp, &path).unwrap();
    }
    let secs = clock.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&out).unwrap();
    println!("raw_mcap_write: {secs:.3} seconds, {bytes} bytes written, {messages} messages");
}
