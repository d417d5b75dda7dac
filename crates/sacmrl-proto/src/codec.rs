//! The codec of every sacmrl.v1 service and client: prost's, except that a request whose bytes
//! do not decode as its message is INVALID_ARGUMENT (the client sent bad bytes) instead of
//! tonic-prost's INTERNAL (which says the server is at fault). Framing errors below the
//! message (an invalid compression flag, a truncated frame) stay as tonic reports them: the
//! gRPC specification requires INTERNAL for those.

use std::marker::PhantomData;

use prost::Message;
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic_prost::ProstCodec;

/// [`ProstCodec`] with decode errors as INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct SacmrlCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for SacmrlCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for SacmrlCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = <ProstCodec<T, U> as Codec>::Encoder;
    type Decoder = SacmrlDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::raw_encoder(BufferSettings::default())
    }

    fn decoder(&mut self) -> Self::Decoder {
        SacmrlDecoder { _pd: PhantomData }
    }
}

/// Decodes `U`; a malformed message is INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct SacmrlDecoder<U> {
    _pd: PhantomData<U>,
}

impl<U: Message + Default> Decoder for SacmrlDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf).map(Some).map_err(|e| {
            Status::invalid_argument(format!("the message does not decode as protobuf: {e}"))
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        BufferSettings::default()
    }
}
