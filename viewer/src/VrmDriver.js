/**
 * Writes rig weights into a VRM model's expressions (`@pixiv/three-vrm`), by name.
 *
 * A VRM file names its expressions: the presets (VRM 1.0 `happy angry sad relaxed surprised aa ih
 * ou ee oh blink blinkLeft blinkRight lookUp lookDown lookLeft lookRight neutral`; three-vrm
 * reads VRM 0.x `joy sorrow fun a i u e o blink_l …` as the same presets) and any custom ones.
 * Those names are what the page sends in its `hello`, and the bridge answers with a rig of the
 * ones its profile drives (the `vrm` profile; its aliases cover VRM 0.x names too).
 *
 * The model's own rules stay in force, because weights go through the expression manager, not
 * into the morph targets: an expression with `overrideBlink`/`overrideLookAt`/`overrideMouth`
 * `block` (or `blend`) holds back the blink, look and mouth expressions while it is on, as the
 * VRM 1.0 specification says. `isBinary` expressions snap at 0.5.
 *
 * Same interface as {@link MorphDriver} (targetNames, bind, apply, neutral, influences), plus
 * {@link VrmDriver#update}, which the page calls every screen refresh.
 */
export class VrmDriver {

	/**
	 * @param {object} vrm the VRM from `gltf.userData.vrm`.
	 */
	constructor( vrm ) {

		this.vrm = vrm;
		/** @type {object|null} */
		this.expressions = vrm.expressionManager ?? null;
		/** @type {string[]} the model's expression names, in the model's order. */
		this.targetNames = this.expressions ? this.expressions.expressions.map( ( e ) => e.expressionName ) : [];
		/** @type {Array<string|null>} per rig index, the expression it drives. */
		this.bindings = [];
		/** @type {string[]} */
		this.bound = [];
		/** @type {string[]} */
		this.unbound = [];
		/**
		 * Set once frames carry `pose.eyes` and the model has a look-at: the gaze then goes
		 * through VRM's lookAt (bones or its own look expressions, as the file says), and the
		 * rig's look* weights are left out so the eyes do not turn twice.
		 * @type {boolean}
		 */
		this.gazeByPose = false;
		/** @type {import('three').Mesh[]} meshes with morph targets (for inspection). */
		this.meshes = [];
		vrm.scene.traverse( ( object ) => {

			if ( object.isMesh && object.morphTargetInfluences?.length ) this.meshes.push( object );

		} );

	}

	/**
	 * Binds a rig to the model's expressions: a rig name is an expression name, or (case and
	 * separators aside) the same name.
	 *
	 * @param {string[]} rigTargets
	 * @returns {{bound: string[], unbound: string[]}}
	 */
	bind( rigTargets ) {

		const byFold = new Map( this.targetNames.map( ( name ) => [ fold( name ), name ] ) );
		this.bindings = rigTargets.map( ( name ) => ( this.targetNames.includes( name ) ? name : byFold.get( fold( name ) ) ?? null ) );
		this.bound = rigTargets.filter( ( _, i ) => this.bindings[ i ] !== null );
		this.unbound = rigTargets.filter( ( _, i ) => this.bindings[ i ] === null );
		return { bound: this.bound, unbound: this.unbound };

	}

	/**
	 * Sets one expression weight per rig target; the morph targets follow on the next
	 * {@link VrmDriver#update}.
	 *
	 * @param {ArrayLike<number>} weights in rig order, 0..1.
	 */
	apply( weights ) {

		if ( ! this.expressions ) return;
		const n = Math.min( weights.length, this.bindings.length );
		for ( let i = 0; i < n; i ++ ) {

			const name = this.bindings[ i ];
			if ( name === null || ( this.gazeByPose && LOOK.has( name ) ) ) continue;
			this.expressions.setValue( name, weights[ i ] );

		}

	}

	/** From now on the gaze comes from `pose.eyes` (see {@link VrmDriver#gazeByPose}). */
	useGazeFromPose() {

		if ( this.gazeByPose ) return;
		this.gazeByPose = true;
		for ( const name of LOOK ) if ( this.targetNames.includes( name ) ) this.expressions.setValue( name, 0 );

	}

	/** Every expression to 0 (the neutral face). */
	neutral() {

		this.expressions?.resetValues();

	}

	/**
	 * Advances the VRM by `delta` seconds: humanoid (normalized to raw bones), look-at,
	 * expressions (with their override rules), constraints, spring bones, MToon.
	 *
	 * @param {number} delta
	 */
	update( delta ) {

		this.vrm.update( delta );

	}

	/**
	 * The expressions' weights by name, as set (before override rules).
	 *
	 * @returns {Object<string, number>}
	 */
	influences() {

		/** @type {Object<string, number>} */
		const result = {};
		for ( const name of this.targetNames ) result[ name ] = this.expressions.getValue( name ) ?? 0;
		return result;

	}

	/**
	 * The model's morph-target influences by target name, after the expressions and their
	 * override rules were applied (the largest over meshes sharing a name).
	 *
	 * @returns {Object<string, number>}
	 */
	morphInfluences() {

		/** @type {Object<string, number>} */
		const result = {};
		for ( const mesh of this.meshes ) {

			for ( const [ name, index ] of Object.entries( mesh.morphTargetDictionary ?? {} ) ) {

				result[ name ] = Math.max( result[ name ] ?? 0, mesh.morphTargetInfluences[ index ] );

			}

		}

		return result;

	}

}

/** The VRM look expressions, which a look-at of type `expression` sets itself. */
const LOOK = new Set( [ 'lookUp', 'lookDown', 'lookLeft', 'lookRight' ] );

/**
 * @param {string} name
 * @returns {string} lower case, separators dropped.
 */
function fold( name ) {

	return name.toLowerCase().replace( /[^a-z0-9]/g, '' );

}
