//! [`ReachCodec`]: Ballista's physical codec, plus reachflow's [`SessionsExec`].

use std::sync::Arc;

use ballista_core::serde::BallistaPhysicalExtensionCodec;
use datafusion::error::{DataFusionError, Result};
use datafusion::execution::TaskContext;
use datafusion::physical_plan::ExecutionPlan;
use datafusion_proto::physical_plan::{PhysicalExtensionCodec, PhysicalProtoConverterExtension};

use super::exec::SessionsExec;
use crate::runner::frames::SessionWork;

/// Marks an encoded [`SessionsExec`]: a protobuf message never starts with a zero byte, so
/// Ballista's own nodes (which go through the same codec) cannot be taken for one.
const TAG: &[u8] = b"\0reachflow-sessions-v1\0";

/// The codec the scheduler, the executors and the submitting run share.
#[derive(Debug, Default)]
pub struct ReachCodec {
    inner: BallistaPhysicalExtensionCodec,
}

impl PhysicalExtensionCodec for ReachCodec {
    fn try_decode(
        &self,
        buf: &[u8],
        inputs: &[Arc<dyn ExecutionPlan>],
        ctx: &TaskContext,
        proto_converter: &dyn PhysicalProtoConverterExtension,
    ) -> Result<Arc<dyn ExecutionPlan>> {
        match buf.strip_prefix(TAG) {
            Some(json) => {
                let work: Vec<SessionWork> = serde_json::from_slice(json).map_err(|e| {
                    DataFusionError::Internal(format!(
                        "a reachflow frame pass that this build cannot read: {e} (run the same \
                         reachflow build on every node)"
                    ))
                })?;
                Ok(Arc::new(SessionsExec::new(work)))
            }
            None => self.inner.try_decode(buf, inputs, ctx, proto_converter),
        }
    }

    fn try_encode(
        &self,
        node: Arc<dyn ExecutionPlan>,
        buf: &mut Vec<u8>,
        proto_converter: &dyn PhysicalProtoConverterExtension,
    ) -> Result<()> {
        match node.downcast_ref::<SessionsExec>() {
            Some(exec) => {
                buf.extend_from_slice(TAG);
                serde_json::to_writer(&mut *buf, exec.work())
                    .map_err(|e| DataFusionError::Internal(e.to_string()))
            }
            None => self.inner.try_encode(node, buf, proto_converter),
        }
    }
}
