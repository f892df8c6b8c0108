//! glTF files written by tests: base64 data URIs, little-endian floats,
//! a `.gltf` with its buffer embedded, a GLB.
#![allow(dead_code)]

use serde_json::{json, Value};

pub fn b64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in data.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k)) as usize & 63] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

pub fn data_uri(data: &[u8]) -> String {
    format!("data:application/octet-stream;base64,{}", b64(data))
}

pub fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|f| f.to_le_bytes()).collect()
}

/// `.gltf` bytes with `bin` as buffer 0 in a data URI.
pub fn embedded(mut j: Value, bin: &[u8]) -> Vec<u8> {
    j["buffers"] = json!([{"byteLength": bin.len(), "uri": data_uri(bin)}]);
    serde_json::to_vec(&j).unwrap()
}

/// A GLB with `j` (buffers set to the BIN chunk) and `bin`.
pub fn glb(mut j: Value, bin: &[u8]) -> Vec<u8> {
    j["buffers"] = json!([{"byteLength": bin.len()}]);
    let mut text = serde_json::to_vec(&j).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend(((12 + 8 + text.len() + 8 + bin.len()) as u32).to_le_bytes());
    out.extend((text.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&text);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    out
}
