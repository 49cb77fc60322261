//! How the independent pieces of one computation are run: the folds of a tabular BOPAH step,
//! the heads of an ensemble, the validation trajectories of a hypergradient. The algorithms
//! have no threads of their own; they hand the pieces to a [`FoldMap`] and combine the results
//! in item order, so the numbers do not depend on which map ran them. [`Sequential`] runs them
//! in order; a caller may supply a parallel map (the service's job threads, rayon on the
//! command line).

/// Map `f` over `items`, returning the results in item order.
pub trait FoldMap: Sync {
    fn map<T: Send, R: Send>(&self, items: &mut [T], f: &(dyn Fn(&mut T) -> R + Sync)) -> Vec<R>;
}

/// Run the pieces one after the other.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sequential;

impl FoldMap for Sequential {
    fn map<T: Send, R: Send>(&self, items: &mut [T], f: &(dyn Fn(&mut T) -> R + Sync)) -> Vec<R> {
        items.iter_mut().map(f).collect()
    }
}
