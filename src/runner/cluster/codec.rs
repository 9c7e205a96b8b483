//! [`ReachCodec`]: Ballista's physical codec, plus reachflow's plans ([`PartsExec`] of sessions
//! or of an experiment's loops).

use std::sync::Arc;

use ballista_core::serde::BallistaPhysicalExtensionCodec;
use datafusion::error::{DataFusionError, Result};
use datafusion::execution::TaskContext;
use datafusion::physical_plan::ExecutionPlan;
use datafusion_proto::physical_plan::{PhysicalExtensionCodec, PhysicalProtoConverterExtension};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::exec::{Parts, PartsExec};
use super::{LoopParts, SessionParts};

/// Mark an encoded plan of reachflow's: a protobuf message never starts with a zero byte, so
/// Ballista's own nodes (which go through the same codec) cannot be taken for one.
const SESSIONS: &[u8] = b"\0reachflow-sessions-v2\0";
const LOOPS: &[u8] = b"\0reachflow-loops-v1\0";

/// The codec the scheduler, the executors and the submitting run share.
#[derive(Debug, Default)]
pub struct ReachCodec {
    inner: BallistaPhysicalExtensionCodec,
}

/// The plan of the parts encoded (as CBOR) in `bytes`, over `inputs` (the partitions it runs).
fn decode<P: Parts + DeserializeOwned>(
    bytes: &[u8],
    inputs: &[Arc<dyn ExecutionPlan>],
) -> Result<Arc<dyn ExecutionPlan>> {
    let parts: P = ciborium::from_reader(bytes).map_err(|e| {
        DataFusionError::Internal(format!(
            "a reachflow plan that this build cannot read: {e} (run the same reachflow build on \
             every node)"
        ))
    })?;
    let [input] = inputs else {
        return Err(DataFusionError::Internal(format!(
            "a reachflow plan with {} inputs, not one (run the same reachflow build on every node)",
            inputs.len()
        )));
    };
    Ok(Arc::new(PartsExec::with_input(
        Arc::new(parts),
        input.clone(),
    )?))
}

/// Append `tag` and `node`'s parts (as CBOR) to `buf`, if `node` is a plan of `P`.
fn encode<P: Parts + Serialize>(
    node: &Arc<dyn ExecutionPlan>,
    tag: &[u8],
    buf: &mut Vec<u8>,
) -> Option<Result<()>> {
    let exec = node.downcast_ref::<PartsExec<P>>()?;
    buf.extend_from_slice(tag);
    Some(
        ciborium::into_writer(exec.parts().as_ref(), &mut *buf)
            .map_err(|e| DataFusionError::Internal(e.to_string())),
    )
}

impl PhysicalExtensionCodec for ReachCodec {
    fn try_decode(
        &self,
        buf: &[u8],
        inputs: &[Arc<dyn ExecutionPlan>],
        ctx: &TaskContext,
        proto_converter: &dyn PhysicalProtoConverterExtension,
    ) -> Result<Arc<dyn ExecutionPlan>> {
        if let Some(b) = buf.strip_prefix(SESSIONS) {
            decode::<SessionParts>(b, inputs)
        } else if let Some(b) = buf.strip_prefix(LOOPS) {
            decode::<LoopParts>(b, inputs)
        } else {
            self.inner.try_decode(buf, inputs, ctx, proto_converter)
        }
    }

    fn try_encode(
        &self,
        node: Arc<dyn ExecutionPlan>,
        buf: &mut Vec<u8>,
        proto_converter: &dyn PhysicalProtoConverterExtension,
    ) -> Result<()> {
        encode::<SessionParts>(&node, SESSIONS, buf)
            .or_else(|| encode::<LoopParts>(&node, LOOPS, buf))
            .unwrap_or_else(|| self.inner.try_encode(node, buf, proto_converter))
    }
}
