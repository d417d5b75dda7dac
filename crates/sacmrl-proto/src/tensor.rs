//! Packed tensors: `v1::Tensor` from and to plain slices, with every check on the way in.

use crate::WireError;
use crate::v1;

/// The name of a wire dtype value, for error messages.
fn dtype_name(value: i32) -> String {
    match v1::DType::try_from(value) {
        Ok(v1::DType::DtypeUnspecified) => "unspecified".to_string(),
        Ok(v1::DType::DtypeF32) => "f32".to_string(),
        Ok(v1::DType::DtypeI64) => "i64".to_string(),
        Err(_) => format!("unknown value {value}"),
    }
}

fn wire_shape(shape: &[usize], len: usize) -> Vec<u32> {
    assert_eq!(
        shape.iter().product::<usize>(),
        len,
        "tensor shape {shape:?} does not hold {len} values"
    );
    shape
        .iter()
        .map(|&d| u32::try_from(d).expect("tensor dimensions fit in u32"))
        .collect()
}

/// A packed little-endian `f32` tensor. Panics if `data.len()` is not the product of `shape`
/// (a bug of the sender, never of the peer).
pub fn f32_tensor(shape: &[usize], data: &[f32]) -> v1::Tensor {
    let shape = wire_shape(shape, data.len());
    let mut bytes = Vec::with_capacity(data.len() * 4);
    for x in data {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    v1::Tensor {
        dtype: v1::DType::DtypeF32.into(),
        shape,
        data: bytes,
    }
}

/// A packed little-endian `i64` tensor. Panics if `data.len()` is not the product of `shape`.
pub fn i64_tensor(shape: &[usize], data: &[i64]) -> v1::Tensor {
    let shape = wire_shape(shape, data.len());
    let mut bytes = Vec::with_capacity(data.len() * 8);
    for x in data {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    v1::Tensor {
        dtype: v1::DType::DtypeI64.into(),
        shape,
        data: bytes,
    }
}

/// Checks presence, dtype, shape and byte length; returns the raw data.
fn checked<'a>(
    t: Option<&'a v1::Tensor>,
    field: &'static str,
    dtype: v1::DType,
    expected_name: &'static str,
    elem_bytes: usize,
    shape: &[usize],
) -> Result<&'a [u8], WireError> {
    let Some(t) = t else {
        return Err(WireError::Missing {
            field: field.to_string(),
        });
    };
    if t.dtype != i32::from(dtype) {
        return Err(WireError::DType {
            field: field.to_string(),
            expected: expected_name,
            got: dtype_name(t.dtype),
        });
    }
    let same_shape = t.shape.len() == shape.len()
        && t.shape
            .iter()
            .zip(shape)
            .all(|(&got, &want)| u64::from(got) == want as u64);
    if !same_shape {
        return Err(WireError::Shape {
            field: field.to_string(),
            expected: shape.to_vec(),
            got: t.shape.clone(),
        });
    }
    let expected_bytes = shape.iter().product::<usize>() * elem_bytes;
    if t.data.len() != expected_bytes {
        return Err(WireError::DataLength {
            field: field.to_string(),
            expected_bytes,
            got_bytes: t.data.len(),
        });
    }
    Ok(&t.data)
}

/// Reads an `f32` tensor of exactly `shape`: checks that it is present, its dtype, its shape
/// and its byte length, and rejects NaN and ±inf ([`WireError::NonFinite`] with the row-major
/// flat index of the first one).
pub fn read_f32(
    t: Option<&v1::Tensor>,
    field: &'static str,
    shape: &[usize],
) -> Result<Vec<f32>, WireError> {
    let data = checked(t, field, v1::DType::DtypeF32, "f32", 4, shape)?;
    let mut out = Vec::with_capacity(data.len() / 4);
    for (index, bytes) in data.chunks_exact(4).enumerate() {
        let x = f32::from_le_bytes(bytes.try_into().expect("chunks of 4 bytes"));
        if !x.is_finite() {
            return Err(WireError::NonFinite {
                field: field.to_string(),
                index,
            });
        }
        out.push(x);
    }
    Ok(out)
}

/// Reads an `i64` tensor of exactly `shape`: checks that it is present, its dtype, its shape
/// and its byte length (value ranges are the caller's to check).
pub fn read_i64(
    t: Option<&v1::Tensor>,
    field: &'static str,
    shape: &[usize],
) -> Result<Vec<i64>, WireError> {
    let data = checked(t, field, v1::DType::DtypeI64, "i64", 8, shape)?;
    Ok(data
        .chunks_exact(8)
        .map(|bytes| i64::from_le_bytes(bytes.try_into().expect("chunks of 8 bytes")))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_bit_for_bit() {
        let data = [0.0f32, -0.0, 1.5, -3.25e-7, f32::MAX, f32::MIN_POSITIVE];
        let t = f32_tensor(&[2, 3], &data);
        assert_eq!(t.shape, vec![2, 3]);
        assert_eq!(t.data.len(), 24);
        // Little-endian on the wire whatever the host: 1.5 = 0x3FC00000.
        assert_eq!(&t.data[8..12], &[0x00, 0x00, 0xC0, 0x3F]);
        let back = read_f32(Some(&t), "x", &[2, 3]).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&data));

        let ints = [-1i64, 0, 4, i64::MIN, i64::MAX];
        let t = i64_tensor(&[5], &ints);
        assert_eq!(&t.data[..8], &[0xFF; 8]);
        assert_eq!(read_i64(Some(&t), "a", &[5]).unwrap(), ints);
        // An empty tensor is fine when the shape says so.
        let t = f32_tensor(&[0, 4], &[]);
        assert!(read_f32(Some(&t), "e", &[0, 4]).unwrap().is_empty());
    }

    #[test]
    fn rejects_what_does_not_match() {
        let t = f32_tensor(&[2, 3], &[0.0; 6]);
        let e = read_f32(None, "obs", &[2, 3]).unwrap_err();
        assert_eq!(
            e,
            WireError::Missing {
                field: "obs".into()
            }
        );
        let e = read_i64(Some(&t), "obs", &[2, 3]).unwrap_err();
        assert_eq!(e.reason(), "dtype");
        assert_eq!(e.to_string(), "tensor `obs` has dtype f32, expected i64");
        let e = read_f32(Some(&t), "obs", &[3, 2]).unwrap_err();
        assert_eq!(e.reason(), "shape");
        let e = read_f32(Some(&t), "obs", &[2, 3, 1]).unwrap_err();
        assert_eq!(e.reason(), "shape");
        let mut short = t.clone();
        short.data.pop();
        let e = read_f32(Some(&short), "obs", &[2, 3]).unwrap_err();
        assert_eq!(
            e,
            WireError::DataLength {
                field: "obs".into(),
                expected_bytes: 24,
                got_bytes: 23
            }
        );
        let mut odd = t.clone();
        odd.dtype = 9;
        let e = read_f32(Some(&odd), "obs", &[2, 3]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "tensor `obs` has dtype unknown value 9, expected f32"
        );
        odd.dtype = 0;
        assert!(
            read_f32(Some(&odd), "obs", &[2, 3])
                .unwrap_err()
                .to_string()
                .contains("unspecified")
        );
    }

    #[test]
    fn rejects_nan_and_infinities_with_their_index() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut data = [1.0f32; 6];
            data[4] = bad;
            let t = f32_tensor(&[2, 3], &data);
            assert_eq!(
                read_f32(Some(&t), "reward", &[2, 3]).unwrap_err(),
                WireError::NonFinite {
                    field: "reward".into(),
                    index: 4
                }
            );
        }
    }

    #[test]
    #[should_panic(expected = "does not hold")]
    fn building_with_a_wrong_length_panics() {
        let _ = f32_tensor(&[2, 2], &[0.0; 3]);
    }
}
