//! The autodiff side that the sparse ([`super::fast`]) and the dense ([`super::dense`]) convolution
//! extensions share: both ops are `y = conv(x, W; geometry) + b`, linear in `x` and in `W`, so one
//! recorded step serves both, and only the three gradient kernels (and what `geometry` is: a
//! rulebook, a padding) differ.

use std::marker::PhantomData;

use burn::backend::Backend;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::tensor::FloatTensor;

/// The gradients of one convolution op on a concrete backend `B`.
pub(crate) trait ConvGradients<B: Backend>: std::fmt::Debug + Send + 'static {
    /// What the op needs beside its three tensors.
    type Geometry: Clone + std::fmt::Debug + Send + 'static;
    /// `grad` (of the output), `weight` -> the gradient of `x`.
    fn x_grad(
        grad: FloatTensor<B>,
        weight: FloatTensor<B>,
        geometry: &Self::Geometry,
    ) -> FloatTensor<B>;
    /// `x`, `grad` -> the gradient of the weight.
    fn weight_grad(
        x: FloatTensor<B>,
        grad: FloatTensor<B>,
        geometry: &Self::Geometry,
    ) -> FloatTensor<B>;
    /// `grad` -> the gradient of the bias.
    fn bias_grad(grad: FloatTensor<B>) -> FloatTensor<B>;
}

/// The backward step recorded for an op whose gradients are `G`'s.
#[derive(Debug)]
struct ConvBackward<G>(PhantomData<G>);

impl<B: Backend, G: ConvGradients<B>> Backward<B, 3> for ConvBackward<G> {
    /// Checkpointed `x` (needed for the weight gradient), `weight` (for the input gradient) and
    /// the geometry.
    type State = (Option<NodeId>, Option<NodeId>, G::Geometry);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x_state, weight_state, geometry) = ops.state;
        let x = x_state.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        let weight =
            weight_state.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        if let (Some(node), Some(weight)) = (node_x, weight) {
            grads.register::<B>(node.id, G::x_grad(grad.clone(), weight, &geometry));
        }
        if let (Some(node), Some(x)) = (node_weight, x) {
            grads.register::<B>(node.id, G::weight_grad(x, grad.clone(), &geometry));
        }
        if let Some(node) = node_bias {
            grads.register::<B>(node.id, G::bias_grad(grad));
        }
    }
}

/// Runs `forward` on the inner backend's tensors and, where an input is tracked, records the step
/// whose gradients are `G`'s.
pub(crate) fn record<B, C, G>(
    x: FloatTensor<Autodiff<B, C>>,
    weight: FloatTensor<Autodiff<B, C>>,
    bias: FloatTensor<Autodiff<B, C>>,
    geometry: G::Geometry,
    forward: impl FnOnce(FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, G::Geometry) -> FloatTensor<B>,
) -> FloatTensor<Autodiff<B, C>>
where
    B: Backend,
    C: CheckpointStrategy,
    G: ConvGradients<B>,
{
    let x_tracked = x.is_tracked();
    let weight_tracked = weight.is_tracked();
    let prep = ConvBackward::<G>(PhantomData)
        .prepare::<C>([x.node(), weight.node(), bias.node()])
        .compute_bound()
        .stateful();
    match prep {
        OpsKind::Tracked(mut prep) => {
            // x is only needed for the weight gradient, and the weight for the input one.
            let x_state = weight_tracked.then(|| prep.checkpoint(&x));
            let weight_state = x_tracked.then(|| prep.checkpoint(&weight));
            let out = forward(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
                geometry.clone(),
            );
            prep.finish((x_state, weight_state, geometry), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
            geometry,
        )),
    }
}
