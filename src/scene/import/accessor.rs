//! Accessor reads (glTF 2.0 spec, section 3.6.2 "Accessors"): every range
//! is checked against the buffer view before a byte is read (offset, count,
//! `byteStride` no smaller than the element), normalized integers become
//! floats by the spec's rules (section 3.6.2.2), sparse substitution is
//! applied (section 3.6.2.3), and a sparse accessor without a buffer view
//! (zero-filled) may not declare more than the file's size can justify.

use gltf::accessor::{DataType, Dimensions};

use super::{le_u32, Ctx, R};

/// Where an accessor's elements are, after every range has been checked.
struct Ranges<'b> {
    /// The bytes of the `count` elements and their stride (None: zero-filled).
    base: Option<(&'b [u8], usize)>,
    sparse: Option<SparseRanges<'b>>,
}

/// The sparse substitutions of an accessor.
struct SparseRanges<'b> {
    count: usize,
    /// Bytes per index (1, 2 or 4).
    index_size: usize,
    /// Bytes and stride of the indices, then of the values.
    indices: (&'b [u8], usize),
    values: (&'b [u8], usize),
}

impl Ctx<'_> {
    /// The bytes for `count` elements of `elem` bytes from `offset` in `view`,
    /// with the stride, after checking that they fit.
    fn strided(
        &self,
        what: &str,
        view: &gltf::buffer::View,
        offset: usize,
        count: usize,
        elem: usize,
    ) -> R<(&[u8], usize)> {
        let stride = view.stride().unwrap_or(elem);
        if stride < elem {
            return Err(format!(
                "{what}: bufferView {} has byteStride {stride}, smaller than the {elem}-byte element",
                view.index()
            ));
        }
        if count == 0 {
            return Ok((&[], stride));
        }
        let need = (stride as u64)
            .checked_mul(count as u64 - 1)
            .and_then(|v| v.checked_add(offset as u64 + elem as u64))
            .unwrap_or(u64::MAX);
        if need > view.length() as u64 {
            return Err(format!(
                "{what}: {count} elements of {elem} bytes (stride {stride}) from byteOffset {offset} need {need} bytes, but bufferView {} has {}",
                view.index(),
                view.length()
            ));
        }
        Ok((&self.view_bytes(view)[offset..need as usize], stride))
    }

    /// Checks that the elements (`elem` bytes each) and any sparse indices
    /// and values of `acc` lie inside their data, and says where they are.
    fn ranges(&self, acc: &gltf::Accessor, what: &str, elem: usize) -> R<Ranges<'_>> {
        let count = acc.count();
        let base = match acc.view() {
            Some(view) => Some(self.strided(what, &view, acc.offset(), count, elem)?),
            None => {
                self.check_zero_fill(what, count, elem)?;
                None
            }
        };
        let sparse = match acc.sparse() {
            Some(sparse) => {
                let n = sparse.count();
                if n > count {
                    return Err(format!("{what}: sparse count {n} exceeds the accessor count {count}"));
                }
                let indices = sparse.indices();
                let index_size = indices.index_type().size();
                let ibytes = self.strided(
                    &format!("{what} (sparse indices)"),
                    &indices.view(),
                    indices.offset(),
                    n,
                    index_size,
                )?;
                let values = sparse.values();
                let vbytes =
                    self.strided(&format!("{what} (sparse values)"), &values.view(), values.offset(), n, elem)?;
                Some(SparseRanges { count: n, index_size, indices: ibytes, values: vbytes })
            }
            None => None,
        };
        Ok(Ranges { base, sparse })
    }

    /// The range checks of [`Ctx::read_accessor`] without reading.
    pub(super) fn check_bounds(&self, acc: &gltf::Accessor, what: &str) -> R<()> {
        let elem = acc.data_type().size() * acc.dimensions().multiplicity();
        self.ranges(acc, what, elem).map(|_| ())
    }

    /// Reads an accessor element by element (sparse substitution included);
    /// `decode` turns the `elem` bytes of one element into a value.
    fn read_accessor<T: Clone>(
        &self,
        acc: &gltf::Accessor,
        what: &str,
        elem: usize,
        decode: impl Fn(&[u8]) -> T,
    ) -> R<Vec<T>> {
        let count = acc.count();
        let ranges = self.ranges(acc, what, elem)?;
        let mut out = match ranges.base {
            Some((bytes, stride)) => {
                let mut out = Vec::with_capacity(count);
                for i in 0..count {
                    out.push(decode(&bytes[i * stride..i * stride + elem]));
                }
                out
            }
            None => vec![decode(&vec![0u8; elem]); count],
        };
        if let Some(sparse) = ranges.sparse {
            let ((ibytes, istride), (vbytes, vstride)) = (sparse.indices, sparse.values);
            for k in 0..sparse.count {
                let index = le_uint(&ibytes[k * istride..], sparse.index_size) as usize;
                if index >= count {
                    return Err(format!("{what}: sparse index {index} is out of range (accessor count {count})"));
                }
                out[index] = decode(&vbytes[k * vstride..k * vstride + elem]);
            }
        }
        Ok(out)
    }

    /// Reads a float vector accessor (normalized integers converted) into
    /// `N` components, padding missing ones with `pad`.
    pub(super) fn read_floats<const N: usize>(
        &self,
        acc: &gltf::Accessor,
        what: &str,
        dims: &[usize],
        pad: f32,
    ) -> R<Vec<[f32; N]>> {
        let d = vector_dims(acc, what, dims)?;
        let dt = acc.data_type();
        let normalized = acc.normalized();
        let cs = dt.size();
        self.read_accessor(acc, what, cs * d, |e| {
            let mut v = [pad; N];
            for (c, slot) in v.iter_mut().enumerate().take(d) {
                *slot = decode_component(&e[c * cs..], dt, normalized);
            }
            v
        })
    }

    /// Reads a JOINTS_n accessor: VEC4 of unsigned bytes or shorts (glTF
    /// 2.0 spec, section 3.7.2.1), not normalized.
    pub(super) fn read_joints(&self, acc: &gltf::Accessor, what: &str) -> R<Vec<[u16; 4]>> {
        vector_dims(acc, what, &[4])?;
        let dt = acc.data_type();
        if !matches!(dt, DataType::U8 | DataType::U16) || acc.normalized() {
            return Err(format!(
                "{what}: accessor {} has component type {dt:?}{}, expected unsigned bytes or shorts",
                acc.index(),
                if acc.normalized() { " (normalized)" } else { "" }
            ));
        }
        let cs = dt.size();
        self.read_accessor(acc, what, 4 * cs, |e| std::array::from_fn(|c| le_uint(&e[c * cs..], cs) as u16))
    }

    /// Reads a WEIGHTS_n accessor: VEC4 of floats, or of normalized
    /// unsigned bytes or shorts (glTF 2.0 spec, section 3.7.2.1).
    pub(super) fn read_weights(&self, acc: &gltf::Accessor, what: &str) -> R<Vec<[f32; 4]>> {
        let dt = acc.data_type();
        if !(dt == DataType::F32 || matches!(dt, DataType::U8 | DataType::U16) && acc.normalized()) {
            return Err(format!(
                "{what}: accessor {} has component type {dt:?}{}, expected floats or normalized unsigned bytes or shorts",
                acc.index(),
                if acc.normalized() { " (normalized)" } else { "" }
            ));
        }
        self.read_floats::<4>(acc, what, &[4], 0.0)
    }

    /// Reads a MAT4 accessor of floats (inverse bind matrices), column-major.
    pub(super) fn read_matrices(&self, acc: &gltf::Accessor, what: &str) -> R<Vec<[f32; 16]>> {
        if acc.dimensions() != Dimensions::Mat4 || acc.data_type() != DataType::F32 {
            return Err(format!(
                "{what}: accessor {} is {:?} of {:?}, expected MAT4 of floats",
                acc.index(),
                acc.dimensions(),
                acc.data_type()
            ));
        }
        self.read_accessor(acc, what, 64, |e| {
            std::array::from_fn(|c| decode_component(&e[4 * c..], DataType::F32, false))
        })
    }

    /// Reads an index accessor as `u32`s.
    pub(super) fn read_indices(&self, acc: &gltf::Accessor, what: &str) -> R<Vec<u32>> {
        check_index_type(acc, what)?;
        let size = acc.data_type().size();
        self.read_accessor(acc, what, size, |e| le_uint(e, size))
    }

    /// A zero-filled accessor (sparse, without bufferView) is backed only by
    /// its sparse data, so its size is bounded by what the file brought.
    fn check_zero_fill(&self, what: &str, count: usize, elem: usize) -> R<()> {
        let bytes = (count as u64).saturating_mul(elem as u64);
        let limit = self.budget.saturating_mul(16) + (1 << 20);
        if bytes > limit {
            return Err(format!(
                "{what}: a sparse accessor without bufferView declares {count} elements ({bytes} bytes), far more than the file's {} bytes justify",
                self.budget
            ));
        }
        Ok(())
    }
}

/// The component count of a vector accessor, which must be one of `dims`.
pub(super) fn vector_dims(acc: &gltf::Accessor, what: &str, dims: &[usize]) -> R<usize> {
    let d = match acc.dimensions() {
        Dimensions::Scalar => 1,
        Dimensions::Vec2 => 2,
        Dimensions::Vec3 => 3,
        Dimensions::Vec4 => 4,
        other => return Err(format!("{what}: accessor {} has type {other:?}, expected a vector", acc.index())),
    };
    if !dims.contains(&d) {
        return Err(format!("{what}: accessor {} has {d} components, expected {dims:?}", acc.index()));
    }
    Ok(d)
}

/// Index accessors are SCALAR unsigned bytes, shorts or ints.
pub(super) fn check_index_type(acc: &gltf::Accessor, what: &str) -> R<()> {
    if acc.dimensions() != Dimensions::Scalar {
        return Err(format!("{what}: index accessor {} is not SCALAR", acc.index()));
    }
    let dt = acc.data_type();
    if !matches!(dt, DataType::U8 | DataType::U16 | DataType::U32) {
        return Err(format!(
            "{what}: index accessor {} has component type {dt:?}, expected an unsigned integer",
            acc.index()
        ));
    }
    Ok(())
}

/// A little-endian unsigned integer of `size` bytes (1, 2 or 4).
fn le_uint(b: &[u8], size: usize) -> u32 {
    match size {
        1 => b[0] as u32,
        2 => u16::from_le_bytes([b[0], b[1]]) as u32,
        _ => le_u32(b, 0),
    }
}

/// One component of an accessor element as f32, with the glTF rules for
/// normalized integers (signed ones clamped at -1).
fn decode_component(b: &[u8], dt: DataType, normalized: bool) -> f32 {
    let (v, max) = match dt {
        DataType::F32 => return f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        DataType::U8 => (b[0] as f32, 255.0),
        DataType::I8 => (b[0] as i8 as f32, 127.0),
        DataType::U16 => (u16::from_le_bytes([b[0], b[1]]) as f32, 65535.0),
        DataType::I16 => (i16::from_le_bytes([b[0], b[1]]) as f32, 32767.0),
        DataType::U32 => (le_u32(b, 0) as f32, u32::MAX as f32),
    };
    if normalized {
        (v / max).max(-1.0)
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalized_components() {
        assert_eq!(decode_component(&[255], DataType::U8, true), 1.0);
        assert_eq!(decode_component(&[0x80], DataType::I8, true), -1.0);
        assert_eq!(decode_component(&[0x81], DataType::I8, true), -1.0);
        assert_eq!(decode_component(&[0xff, 0xff], DataType::U16, true), 1.0);
        assert_eq!(decode_component(&[0xff, 0x7f], DataType::I16, true), 1.0);
        assert_eq!(decode_component(&[7], DataType::U8, false), 7.0);
        assert_eq!(decode_component(&1.5f32.to_le_bytes(), DataType::F32, false), 1.5);
    }
}
