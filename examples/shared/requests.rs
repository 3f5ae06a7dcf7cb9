//! Request bodies given on the command line, for the examples that run the synthesis core
//! on them: a body whose `features` is an array is a transfer, any other a synthesis.

use anyhow::{Context, Result};
use facesynth::synth::{Face, Model, SynthesizeRequest, TransferRequest};

pub enum Request {
    Synthesize(SynthesizeRequest),
    Transfer(TransferRequest),
}

impl Request {
    /// The `number`-th request (from 1, for the messages) from its JSON body.
    pub fn parse(body: &str, number: usize) -> Result<Request> {
        let value: serde_json::Value =
            serde_json::from_str(body).with_context(|| format!("request {number} is not JSON"))?;
        Ok(if value["features"].is_array() {
            Request::Transfer(
                serde_json::from_value(value).with_context(|| format!("request {number} is not a transfer request"))?,
            )
        } else {
            Request::Synthesize(
                serde_json::from_value(value)
                    .with_context(|| format!("request {number} is not a synthesize request"))?,
            )
        })
    }

    pub fn run(&self, model: &Model) -> Result<Face> {
        match self {
            Request::Synthesize(r) => model.synthesize(r),
            Request::Transfer(r) => model.transfer(r),
        }
        .map_err(|e| anyhow::anyhow!("{e}"))
    }
}
