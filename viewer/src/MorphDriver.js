/**
 * Writes rig weights into a model's morph targets, by name.
 *
 * A glTF avatar often spreads one expression over several meshes (head, teeth, eyelashes) and
 * three.js turns each glTF primitive into its own `Mesh`; every one that carries a target of the
 * same name is driven. Names are looked up in `mesh.morphTargetDictionary` (filled by GLTFLoader
 * from `mesh.extras.targetNames`) and weights written into `mesh.morphTargetInfluences`.
 *
 * The bridge answers the viewer's `hello` with a rig made of the mesh's own names, so an exact
 * match is the rule. As a fallback, for a bridge that answers with canonical names, a rig name
 * also matches a mesh name that is the same after {@link MorphDriver.canonicalName}
 * (`blendShape1.mouthSmile_L` and `mouthSmileLeft` both become `mouthsmileleft`).
 */
export class MorphDriver {

	/**
	 * @param {import('three').Object3D} root the loaded model.
	 */
	constructor( root ) {

		/** @type {import('three').Mesh[]} meshes that carry at least one named morph target. */
		this.meshes = [];
		root.traverse( ( object ) => {

			if ( object.isMesh && object.morphTargetDictionary && object.morphTargetInfluences ) {

				if ( Object.keys( object.morphTargetDictionary ).length > 0 ) this.meshes.push( object );

			}

		} );

		/** @type {string[]} the model's target names, deduplicated, in model order. */
		this.targetNames = [];
		const seen = new Set();
		for ( const mesh of this.meshes ) {

			for ( const name of Object.keys( mesh.morphTargetDictionary ) ) {

				if ( ! seen.has( name ) ) {

					seen.add( name );
					this.targetNames.push( name );

				}

			}

		}

		/** @type {Array<Array<{mesh: import('three').Mesh, index: number}>>} per rig index. */
		this.bindings = [];
		/** @type {string[]} rig targets driving at least one mesh target. */
		this.bound = [];
		/** @type {string[]} rig targets with no mesh target. */
		this.unbound = [];

	}

	/**
	 * A name reduced to what identifies an ARKit-style blendshape across exporters: the part after
	 * the last `.` or `|` (Blender/Maya mesh prefixes), lower case, `_L`/`_R`/`.L` suffixes spelled
	 * as `left`/`right`, separators removed.
	 *
	 * @param {string} name
	 * @returns {string}
	 */
	static canonicalName( name ) {

		let base = name;
		const cut = Math.max( base.lastIndexOf( '.' ), base.lastIndexOf( '|' ) );
		// Keep a trailing `.L`/`.R` (Blender's side suffix), cut any other dotted prefix.
		if ( cut >= 0 && ! /^[.|][LRlr]$/.test( base.slice( cut ) ) ) base = base.slice( cut + 1 );
		base = base.replace( /[._\s-]([LR])$/i, ( _, side ) => ( side.toUpperCase() === 'L' ? 'Left' : 'Right' ) );
		return base.toLowerCase().replace( /[^a-z0-9]/g, '' );

	}

	/**
	 * Picks the rig profile that fits a model's target names: `vrm` for VRoid's own shape keys
	 * (`Fcl_ALL_Joy`, `Fcl_MTH_A`, …), `emotion` when it has an `afraid`
	 * target and two more emotions (the paper's per-emotion meshes; the default face has these as
	 * well as ARKit and VRM ones), `vrm` when it has VRM 1.0 visemes (aa, ih, ou, ee, oh),
	 * `emotion` when it has three emotions, `arkit` when it has ARKit blendshapes (jawOpen,
	 * mouthSmileLeft, …), else `emotion`.
	 *
	 * @param {string[]} names
	 * @returns {string}
	 */
	static guessProfile( names ) {

		// VRoid Studio's own shape keys (a VRoid GLB without its VRM extension).
		if ( names.filter( ( name ) => /^Fcl_(ALL|MTH|EYE)_/.test( name ) ).length >= 2 ) return 'vrm';
		const canonical = new Set( names.map( ( name ) => MorphDriver.canonicalName( name ) ) );
		const count = ( list ) => list.filter( ( name ) => canonical.has( name ) ).length;
		// VRM 1.0 presets include happy/angry/sad/surprised but no fear, so `afraid` marks a model
		// made for the emotion profile (the default face carries all three sets).
		const emotions = count( [ 'happy', 'sad', 'angry', 'afraid', 'surprised' ] );
		if ( canonical.has( 'afraid' ) && emotions >= 3 ) return 'emotion';
		if ( count( [ 'aa', 'ih', 'ou', 'ee', 'oh' ] ) >= 2 ) return 'vrm';
		if ( emotions >= 3 ) return 'emotion';
		if ( count( [ 'jawopen', 'mouthsmileleft', 'mouthsmileright', 'browinnerup', 'eyeblinkleft', 'browdownleft', 'mouthfrownleft' ] ) >= 2 ) return 'arkit';
		return 'emotion';

	}

	/**
	 * Binds a rig (the bridge's target names, in weight order) to the model's morph targets.
	 * After calling this, `apply` takes weights in this rig's order.
	 *
	 * @param {string[]} rigTargets
	 * @returns {{bound: string[], unbound: string[]}}
	 */
	bind( rigTargets ) {

		this.bindings = rigTargets.map( () => [] );
		this.bound = [];
		this.unbound = [];
		rigTargets.forEach( ( rigName, rigIndex ) => {

			const wanted = MorphDriver.canonicalName( rigName );
			for ( const mesh of this.meshes ) {

				const dictionary = mesh.morphTargetDictionary;
				let index = dictionary[ rigName ];
				if ( index === undefined ) {

					const fallback = Object.keys( dictionary ).find( ( n ) => MorphDriver.canonicalName( n ) === wanted );
					if ( fallback !== undefined ) index = dictionary[ fallback ];

				}

				if ( index !== undefined ) this.bindings[ rigIndex ].push( { mesh, index } );

			}

			( this.bindings[ rigIndex ].length > 0 ? this.bound : this.unbound ).push( rigName );

		} );
		return { bound: this.bound, unbound: this.unbound };

	}

	/**
	 * Writes one weight per rig target into the bound influences; targets outside the rig keep
	 * their value.
	 *
	 * @param {ArrayLike<number>} weights in rig order, 0..1.
	 */
	apply( weights ) {

		const n = Math.min( weights.length, this.bindings.length );
		for ( let i = 0; i < n; i ++ ) {

			for ( const { mesh, index } of this.bindings[ i ] ) mesh.morphTargetInfluences[ index ] = weights[ i ];

		}

	}

	/** Sets every influence of every driven mesh to 0 (the neutral face). */
	neutral() {

		for ( const mesh of this.meshes ) mesh.morphTargetInfluences.fill( 0 );

	}

	/**
	 * The model's current influences by target name (the largest over meshes sharing a name).
	 *
	 * @returns {Object<string, number>}
	 */
	influences() {

		/** @type {Object<string, number>} */
		const result = {};
		for ( const mesh of this.meshes ) {

			for ( const [ name, index ] of Object.entries( mesh.morphTargetDictionary ) ) {

				const value = mesh.morphTargetInfluences[ index ];
				result[ name ] = Math.max( result[ name ] ?? 0, value );

			}

		}

		return result;

	}

}
